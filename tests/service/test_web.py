"""The web app end to end, in a real headless Chromium (Playwright, WebGL on SwiftShader),
against the real API, Redis and RQ worker processes of conftest.py: upload the real
self-rotation clip through the upload page, watch the job page follow it, see the viewer draw
the avatar and play its motion, download the .glb, find the job in the list; a bad upload's
error on the page; cancel; an API key; phone width; no console errors anywhere.

Screenshots of every page go to $DOPPEL_SCREENSHOT_DIR (default: a pytest tmp dir)."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import time
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest

from api_schemas.jobs import JOB_OPTIONS, JobKind
from api_schemas.kinds import AVAILABLE_KINDS
from service.keys import hash_token
from tests.helpers.jobs import QUICK, submit
from tests.servers import Api, wait_state

pytestmark = pytest.mark.real
playwright_api = pytest.importorskip("playwright.sync_api")

CHROMIUM = Path("/usr/bin/chromium")
# the flags of the field notes: headless, no sandbox (root in a container), SwiftShader WebGL
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run",
                 "--disable-quic", "--enable-unsafe-swiftshader"]
# fast but a whole avatar: ~25-30 s on this CPU with one torch thread
FAST = {"max_frames": "10", "texture_size": "512"}
PHONE = {"width": 390, "height": 844}
BACKGROUND = np.array([233, 237, 242])  # the viewer's clear colour, 0xe9edf2
TERMINAL = {"succeeded", "failed", "cancelled"}


@pytest.fixture(scope="module")
def browser():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} missing: scripts/setup.sh installs it (apt-get install chromium)")
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def screens(tmp_path_factory) -> Path:
    d = Path(os.environ.get("DOPPEL_SCREENSHOT_DIR") or tmp_path_factory.mktemp("screens"))
    d.mkdir(parents=True, exist_ok=True)
    return d


class Page:
    """A fresh browser context and page that records console errors and uncaught
    exceptions. `expected` lists substrings of the browser's own error lines a test provokes
    on purpose (the network line of a refused upload)."""

    def __init__(self, browser, base_url: str, screens: Path, **context) -> None:
        self.ctx = browser.new_context(base_url=base_url, accept_downloads=True, **context)
        self.page = self.ctx.new_page()
        self.page.set_default_timeout(30_000)
        self.screens = screens
        self.errors: list[str] = []
        self.expected: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))

    def shot(self, name: str) -> None:
        self.page.screenshot(path=str(self.screens / f"{name}.png"), full_page=True)

    def close(self) -> None:
        unexpected = [e for e in self.errors if not any(x in e for x in self.expected)]
        self.ctx.close()
        assert not unexpected, f"console errors: {unexpected}"


@pytest.fixture()
def open_page(browser, api, screens):
    pages = []

    def make(base_url: str | None = None, **context) -> Page:
        pages.append(Page(browser, base_url or api.url, screens, **context))
        return pages[-1]

    yield make
    for p in pages:
        p.close()


def canvas(page) -> np.ndarray:
    """The viewer's canvas as (H, W, 3) uint8 RGB (its drawing buffer is preserved)."""
    url = page.evaluate("() => document.querySelector('#viewer canvas').toDataURL('image/png')")
    png = base64.b64decode(url.split(",", 1)[1])
    return cv2.cvtColor(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR),
                        cv2.COLOR_BGR2RGB)


def covered(img: np.ndarray) -> float:
    """Share of pixels the avatar covers: those far from the clear colour."""
    return float((np.abs(img.astype(int) - BACKGROUND).max(axis=2) > 40).mean())


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Share of pixels that differ between two frames."""
    return float((np.abs(a.astype(int) - b.astype(int)).max(axis=2) > 24).mean())


def upload(p: Page, path: Path, options: dict[str, str] | None = None,
           unchecked: tuple[str, ...] = (), reload: bool = True) -> None:
    """Fill the upload page (opened afresh unless `reload` is False) and submit it."""
    pg = p.page
    if reload:
        pg.goto("/")
    pg.set_input_files("#files", str(path))
    assert path.name in pg.inner_text("#file-list")
    pg.select_option("#kind", "monocular")
    for name, value in (options or {}).items():
        sel = f"#opt-{name}"
        if pg.eval_on_selector(sel, "e => e.tagName") == "SELECT":
            pg.select_option(sel, value)
        else:
            pg.fill(sel, value)
    for name in unchecked:
        pg.uncheck(f"#opt-{name}")
    pg.click("#submit")


def job_id_of(pg) -> str:
    pg.wait_for_url("**/jobs/*", timeout=60_000)
    return pg.url.rstrip("/").rsplit("/", 1)[1]


def follow(pg, timeout_s: float, seen: list[str] | None = None) -> list[str]:
    """The states the job page shows (after `seen`) until a terminal one, in order; with
    timeout_s 0, just the state it shows now."""
    seen = list(seen or [])
    deadline = time.monotonic() + timeout_s
    while True:
        s = pg.get_attribute("#job-state", "data-state") or ""
        if s and (not seen or seen[-1] != s):
            seen.append(s)
        if s in TERMINAL or timeout_s == 0:
            return seen
        if time.monotonic() > deadline:
            raise TimeoutError(f"job page still shows {seen} after {timeout_s} s")
        time.sleep(0.2)


def no_overflow(pg) -> None:
    w = pg.evaluate("() => [document.documentElement.scrollWidth, window.innerWidth]")
    assert w[0] <= w[1], f"page is {w[0]} px wide in a {w[1]} px viewport"


def tab_to(pg, selector: str, most: int = 60) -> None:
    """Press Tab until `selector` has the focus (so it is reachable by keyboard)."""
    for _ in range(most):
        pg.keyboard.press("Tab")
        if pg.evaluate("s => document.activeElement === document.querySelector(s)", selector):
            return
    raise AssertionError(f"{selector} not reached with {most} Tab presses")


# the job the first test makes through the page, for the tests after it
made: dict[str, str] = {}


def test_upload_watch_view_download(open_page, client, clips):
    p = open_page()
    pg = p.page
    pg.goto("/")
    p.shot("upload")
    upload(p, clips["real"], FAST, unchecked=("consensus_shape", "frame_refinement"))
    job_id = job_id_of(pg)
    made["job"] = job_id
    # the page follows the stages, with progress and an ETA
    pg.wait_for_function("() => document.querySelector('#job-stage').textContent"
                         ".includes('body fit')", timeout=120_000)
    seen = follow(pg, 0)
    pg.wait_for_function("() => document.querySelector('#job-progress').value > 0.2")
    text = pg.inner_text("#job-progress-text")
    assert "body fit" in text and "left" in text, text
    p.shot("job-running")
    seen = follow(pg, 300, seen)
    assert seen[-1] == "succeeded", (seen, pg.inner_text("#status"))
    assert len(seen) >= 2 and set(seen[:-1]) <= {"queued", "running"}, seen  # it changed
    job = client.get(f"/v1/jobs/{job_id}").json()
    assert job["state"] == "succeeded"
    sent = {"kind": "monocular", "max_frames": 10, "texture_size": 512,
            "consensus_shape": False, "frame_refinement": False}
    assert {k: job["options"][k] for k in sent} == sent  # the form's options reached the API
    assert "100 % done" in pg.inner_text("#job-progress-text")

    # the viewer draws the avatar
    pg.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    still = canvas(pg)
    assert still.shape[0] > 200 and covered(still) > 0.03, covered(still)
    time.sleep(0.4)
    assert changed(still, canvas(pg)) == 0.0  # paused: the same picture

    # play by keyboard: Tab to the button, Space; the picture moves; pause: it stops
    tab_to(pg, "#play")
    assert pg.evaluate("() => getComputedStyle(document.activeElement).outlineStyle") != "none"
    pg.keyboard.press("Space")
    assert pg.get_attribute("#play", "aria-pressed") == "true"
    moving = []
    for _ in range(6):
        time.sleep(0.25)
        moving.append(changed(still, canvas(pg)))
    assert max(moving) > 0.002, moving
    pg.click("#play")
    assert pg.get_attribute("#play", "aria-pressed") == "false"
    time.sleep(0.3)
    a = canvas(pg)
    time.sleep(0.4)
    assert changed(a, canvas(pg)) == 0.0
    # texture off and wireframe on both change a good part of the body's pixels
    body = covered(a)
    pg.click("#texture")
    pg.wait_for_timeout(300)
    bare = canvas(pg)
    assert pg.get_attribute("#texture", "aria-pressed") == "false"
    assert changed(a, bare) > 0.1 * body, (changed(a, bare), body)
    pg.click("#wireframe")
    pg.wait_for_timeout(300)
    wire = canvas(pg)
    assert changed(bare, wire) > 0.05 * body, (changed(bare, wire), body)
    pg.click("#wireframe")
    pg.click("#texture")
    pg.wait_for_timeout(300)
    assert changed(a, canvas(pg)) < 0.001  # both switches back: the first picture again

    # orbit (drag) and zoom (wheel) move the view; "Reset view" brings it back
    pg.eval_on_selector("#viewer canvas", "e => e.scrollIntoView({block: 'center'})")
    c = pg.eval_on_selector("#viewer canvas", "e => { const r = e.getBoundingClientRect();"
                            " return [r.x + r.width / 2, r.y + r.height / 2]; }")
    pg.mouse.move(*c)
    pg.mouse.down()
    pg.mouse.move(c[0] + 120, c[1] + 10, steps=8)
    pg.mouse.up()
    pg.wait_for_timeout(300)
    orbited = canvas(pg)
    assert changed(a, orbited) > 0.3 * body, (changed(a, orbited), body)
    pg.mouse.wheel(0, -400)
    pg.wait_for_timeout(400)
    assert covered(canvas(pg)) > covered(orbited) * 1.1  # closer: the body fills more
    pg.click("#reset-view")
    pg.wait_for_timeout(300)
    assert changed(a, canvas(pg)) < 0.001

    # the overlay video decodes (VP9 in MP4), the metrics table, one button per artifact
    pg.wait_for_function("() => document.querySelector('#overlay').readyState >= 2")
    assert pg.evaluate("() => document.querySelector('#overlay').videoWidth") > 0
    metrics = pg.inner_text("#metrics")
    assert "frames used" in metrics and "total time (s)" in metrics
    arts = {a["name"]: a for a in client.get(f"/v1/jobs/{job_id}/artifacts").json()["items"]}
    buttons = pg.eval_on_selector_all("button.download", "bs => bs.map(b => b.dataset.artifact)")
    assert sorted(buttons) == sorted(arts)
    p.shot("job-succeeded")

    with pg.expect_download() as dl:
        pg.click('button[data-artifact="avatar.glb"]')
    assert dl.value.suggested_filename == "avatar.glb"
    glb = Path(dl.value.path()).read_bytes()
    assert glb[:4] == b"glTF" and int.from_bytes(glb[4:8], "little") == 2
    assert hashlib.sha256(glb).hexdigest() == arts["avatar.glb"]["sha256"]

    # the job list shows it, with its thumbnail and timing
    pg.click("nav >> text=Jobs")
    item = pg.wait_for_selector(f'li.job-item[data-job-id="{job_id}"]')
    assert item.get_attribute("data-state") == "succeeded"
    pg.wait_for_function(
        "id => { const i = document.querySelector(`li[data-job-id='${id}'] img`);"
        " return i && i.complete && i.naturalWidth > 0; }", arg=job_id)
    assert "wall time" in item.inner_text()
    p.shot("jobs")


def test_bad_upload_shows_its_error(open_page, clips):
    p = open_page()
    p.expected.append("status of 415")  # Chromium logs the refused POST itself
    p.expected.append("status of 404")  # the job page of a job that does not exist
    pg = p.page
    pg.goto("/")
    # record what the upload's progress line says (XMLHttpRequest upload events)
    pg.evaluate("""() => { window.said = []; new MutationObserver(() => window.said.push(
        document.querySelector('#upload-text').textContent)).observe(
        document.querySelector('#upload-text'), {childList: true, characterData: true,
                                                  subtree: true}); }""")
    size = clips["png_as_mp4"].stat().st_size
    upload(p, clips["png_as_mp4"], reload=False)
    box = pg.wait_for_selector("#upload-error:not([hidden])")
    text = box.inner_text()
    assert "unsupported_media" in text and "png.mp4 is image/png" in text
    assert "upload MP4, MOV, WebM" in text  # the hint, in plain words
    assert pg.is_enabled("#submit") and pg.is_hidden("#upload-progress")
    said = pg.evaluate("() => window.said")
    done = [s.split(" KiB of ") for s in said if " KiB of " in s]
    assert done and done[-1][0] + " KiB" == done[-1][1], said  # all of it went up
    assert float(done[-1][0]) >= size / 1024 - 0.05, (said, size)  # file + multipart framing
    p.shot("upload-error")
    # the refused file was kept as a failed job: its page says why
    pg.click("#upload-error a")
    pg.wait_for_selector("#job-state[data-state=failed]")
    assert "png.mp4 is image/png" in pg.inner_text("#job-error")
    assert pg.is_hidden("#cancel")
    p.shot("job-failed")
    pg.goto("/jobs/no-such-job")
    text = pg.wait_for_selector("#job-error:not([hidden])").inner_text()
    assert "no job no-such-job" in text and "not_found" in text and "null" not in text


def test_upload_form_follows_the_api_schemas(open_page):
    p = open_page()
    pg = p.page
    pg.goto("/")
    pg.wait_for_selector("#opt-max_frames")
    kinds = pg.eval_on_selector_all("#kind option", "os => os.map(o => [o.value, o.disabled])")
    assert {k for k, _ in kinds} == set(JobKind)
    assert {k for k, off in kinds if not off} == AVAILABLE_KINDS
    assert pg.input_value("#kind") == "monocular"
    for kind in sorted(AVAILABLE_KINDS):
        pg.select_option("#kind", kind)
        ids = pg.eval_on_selector_all("#options [id^=opt-]", "es => es.map(e => e.id.slice(4))")
        model = JOB_OPTIONS.validate_python({"kind": kind})
        assert ids == [f for f in type(model).model_fields if f not in ("kind", "until")], kind


def test_upload_page_by_keyboard(open_page):
    p = open_page()
    pg = p.page
    pg.goto("/")
    tab_to(pg, "#files")  # the hidden file input still takes the focus; its zone shows it
    assert pg.eval_on_selector("#drop-zone", "z => getComputedStyle(z).outlineStyle") == "solid"
    for sel in ("#kind", "#opt-max_frames", "#opt-consensus_shape", "#submit"):
        tab_to(pg, sel, most=8)
        assert pg.evaluate("() => getComputedStyle(document.activeElement).outlineStyle") != "none"
    pg.keyboard.press("Enter")  # no file chosen: said in words, nothing sent
    assert "choose a file" in pg.wait_for_selector("#upload-error:not([hidden])").inner_text()


def test_cancel_from_the_job_page(open_page, clips, client):
    p = open_page()
    pg = p.page
    upload(p, clips["long"])
    job_id = job_id_of(pg)
    pg.wait_for_selector("#cancel:not([hidden])")
    pg.click("#cancel")
    pg.wait_for_selector("#job-state[data-state=cancelled]", timeout=20_000)
    assert "cancelled on request" in pg.inner_text("#job-error")
    assert pg.is_hidden("#cancel")
    assert wait_state(client, job_id, {"cancelled"}, 10)["state"] == "cancelled"


def test_phone_width(open_page):
    assert "job" in made, "needs the job of test_upload_watch_view_download"
    p = open_page(viewport=PHONE)
    pg = p.page
    pg.goto("/")
    no_overflow(pg)
    p.shot("phone-upload")
    pg.goto("/jobs")
    pg.wait_for_selector(f'li.job-item[data-job-id="{made["job"]}"]')
    no_overflow(pg)
    p.shot("phone-jobs")
    pg.goto(f"/jobs/{made['job']}")
    pg.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    box = pg.eval_on_selector("#viewer canvas", "c => c.getBoundingClientRect().width")
    assert 300 <= box <= PHONE["width"]
    assert covered(canvas(pg)) > 0.03
    no_overflow(pg)
    p.shot("phone-job")


@pytest.fixture(scope="module")
def keyed_api(root, local_env, worker):
    """A second API on the same Redis, store and worker, that wants a key."""
    token = "dpl_web-test-0123456789abcdef"
    env = local_env | {"DOPPEL_API_KEY_HASHES": json.dumps([hash_token(token)])}
    a = Api(env, root / "api-web-keyed.log").start()
    yield a, token
    a.stop()


def test_api_key_field(open_page, keyed_api, clips):
    a, token = keyed_api
    with httpx.Client(base_url=a.url, headers={"Authorization": f"Bearer {token}"},
                      timeout=60) as c:
        r = submit(c, clips["small"], QUICK)
        assert r.status_code == 202, r.text
        job = wait_state(c, r.json()["id"], {"succeeded"}, 120)
        arts = {x["name"]: x for x in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
    p = open_page(a.url)
    p.expected.append("status of 401")  # the list asked before the key was given
    pg = p.page
    pg.goto("/jobs")
    assert "unauthorized" in pg.wait_for_selector("#jobs-error:not([hidden])").inner_text()
    assert pg.get_attribute("#key-panel", "open") is not None  # opened to ask for the key
    pg.fill("#api-key", token)
    pg.press("#api-key", "Enter")
    assert pg.inner_text("#key-status") == "key saved"
    p.shot("jobs-api-key")
    pg.reload()
    item = pg.wait_for_selector(f'li.job-item[data-job-id="{job["id"]}"]')
    assert item.get_attribute("data-state") == "succeeded"
    download_matches(pg, job["id"], arts["keypoints.json"])


def download_matches(pg, job_id: str, artifact: dict) -> None:
    """On the job's page, the artifact's download button delivers the bytes the API lists
    (sha256)."""
    pg.goto(f"/jobs/{job_id}")
    button = f'button[data-artifact="{artifact["name"]}"]'
    pg.wait_for_selector(button)
    with pg.expect_download() as dl:
        pg.click(button)
    data = Path(dl.value.path()).read_bytes()
    assert hashlib.sha256(data).hexdigest() == artifact["sha256"]


def test_s3_store_artifacts_with_a_key(open_page, root, s3_api, s3_env, clips):
    """With the S3 store the API redirects downloads to presigned URLs on the store's own
    origin (SeaweedFS here): the page still gets the files, with an API key set too (the
    browser drops the bearer header on the cross-origin hop; the URL is signed)."""
    token = "dpl_web-s3-0123456789abcdef"
    a = Api(s3_env | {"DOPPEL_API_KEY_HASHES": json.dumps([hash_token(token)])},
            root / "api-web-s3-keyed.log").start()  # s3_api's worker runs its jobs
    try:
        with httpx.Client(base_url=a.url, headers={"Authorization": f"Bearer {token}"},
                          timeout=60) as c:
            r = submit(c, clips["small"], QUICK)
            assert r.status_code == 202, r.text
            job = wait_state(c, r.json()["id"], {"succeeded"}, 120)
            arts = {x["name"]: x
                    for x in c.get(f"/v1/jobs/{job['id']}/artifacts").json()["items"]}
        p = open_page(a.url)
        pg = p.page
        pg.add_init_script(f"localStorage.setItem('doppel.apiKey', {json.dumps(token)})")
        answers: list[tuple[int, str]] = []
        pg.on("response", lambda r: answers.append((r.status, r.url)))
        download_matches(pg, job["id"], arts["keypoints.json"])
        store = s3_env["DOPPEL_S3_ENDPOINT_URL"]
        assert (307, f"{a.url}/v1/jobs/{job['id']}/artifacts/keypoints.json") in answers
        assert any(st == 200 and u.startswith(store) and "keypoints.json" in u
                   for st, u in answers)
        pg.goto("/jobs")
        pg.wait_for_function(
            "id => { const i = document.querySelector(`li[data-job-id='${id}'] img`);"
            " return i && i.complete && i.naturalWidth > 0; }", arg=job["id"])
    finally:
        a.stop()


def test_a_head_alone_and_the_viewer_plays_its_expressions(open_page, client, tmp_path):
    """A parts job's head (the real face clip alone, a few frames) gives a head avatar with
    a face that moves; the viewer lists anny's 52 facial actions and its AnimationMixer
    plays their morph weights."""
    from tests.service.test_parts import FACE_CLIP, FAST, check_face, download

    with open(FACE_CLIP, "rb") as f:
        r = client.post("/v1/jobs", files={"files": ("head.mp4", f)},
                        data={"options": json.dumps(FAST)})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 300)
    got = download(client, job["id"], tmp_path, ("avatar.glb", "metrics.json"))
    metrics = json.loads(got["metrics.json"].read_text())
    check_face(got["avatar.glb"], metrics)
    assert metrics["fusion"]["parts"] == ["head"]
    assert 3000 < metrics["export"]["glb_vertices"] < 7000  # the head and neck only
    assert set(metrics["parts"]["skipped"]) == {"body fit", "hand fit"}
    p = open_page()
    pg = p.page
    pg.goto(f"/jobs/{job['id']}")
    pg.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    assert pg.get_attribute("#viewer", "data-expressions") == "52"
    assert "52 facial expressions" in pg.inner_text("#viewer-status")
    names = pg.evaluate("() => document.querySelector('#viewer').viewer.expressions")
    assert "jawOpen" in names and "eyeBlinkLeft" in names
    weights = "() => document.querySelector('#viewer').viewer.expressionWeights()"
    still = np.array(pg.evaluate(weights))
    assert still.shape == (52,)
    time.sleep(0.3)
    assert np.array_equal(still, np.array(pg.evaluate(weights)))  # paused: no change
    pg.click("#play")
    moved = []
    for _ in range(8):
        time.sleep(0.25)
        moved.append(float(np.abs(np.array(pg.evaluate(weights)) - still).max()))
    assert max(moved) > 0.02, moved  # the mixer plays the morph-weight channel
    p.shot("job-parts-head")
