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
from tests.helpers.browser import chromium
from tests.helpers.glb import accessor, animated_locals, world_matrices
from tests.helpers.glb import load as load_glb
from tests.helpers.jobs import QUICK, submit
from tests.servers import REAL, Api, wait_state

pytestmark = pytest.mark.real
pytest.importorskip("playwright.sync_api")  # the whole module drives a browser

# fast but a whole avatar: ~25-30 s on this CPU with one torch thread
FAST = {"max_frames": "10", "texture_size": "512"}
PHONE = {"width": 390, "height": 844}
BACKGROUND = np.array([233, 237, 242])  # the viewer's clear colour, 0xe9edf2
TERMINAL = {"succeeded", "failed", "cancelled"}


@pytest.fixture(scope="module")
def browser():
    with chromium() as b:
        yield b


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
    # the page lists the chosen files from its change handler: wait for it (on a loaded
    # box the list was read before it was drawn)
    pg.wait_for_function("n => document.querySelector('#file-list').innerText.includes(n)",
                         arg=path.name, timeout=15_000)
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


# In the job page: the viewer's avatar.glb posed at capture frames, and frames.glb's mesh of
# the same frame, drawn with the viewer's camera into a float target that holds each pixel's
# world position (metres); per frame, over the pixels both cover, how far apart the two
# surfaces are (pixels more than 5 cm apart are edges where the ray meets another part, and
# left out). Once with the exact skin, once with three.js's own (the first four influences).
SKIN_JS = r"""
async ([id, at]) => {
  const THREE = await import("three");
  const { GLTFLoader } = await import("three/addons/loaders/GLTFLoader.js");
  const { showAvatar, exactSkinShader } = await import("/static/js/viewer.js");
  const get = async (n) => (await fetch(`/v1/jobs/${id}/artifacts/${n}`)).arrayBuffer();
  const [avatar, frames] = await Promise.all([get("avatar.glb"), get("frames.glb")]);
  const head = JSON.parse(new TextDecoder().decode(
    new Uint8Array(avatar, 20, new DataView(avatar).getUint32(12, true))));
  const fps = head.extras.fps;
  const ks = at.map((f) => Math.round(f * (head.extras.frames - 1)));
  const parse = (buf) => new Promise((res, rej) => new GLTFLoader().parse(buf, "", res, rej));
  // a material that writes the world position of the surface into the pixel
  const positions = (skin) => {
    const m = new THREE.MeshBasicMaterial({ side: THREE.DoubleSide });
    m.onBeforeCompile = (sh) => {
      if (skin) skin(sh);
      sh.vertexShader = "varying vec3 vWorld;\n" + sh.vertexShader.replace(
        "#include <project_vertex>",
        "#include <project_vertex>\nvWorld = (modelMatrix * vec4(transformed, 1.0)).xyz;");
      sh.fragmentShader = "varying vec3 vWorld;\n" + sh.fragmentShader.replace(
        "#include <dithering_fragment>",
        "#include <dithering_fragment>\ngl_FragColor = vec4(vWorld, 1.0);");
    };
    m.customProgramCacheKey = () => `positions-${skin ? "exact" : "own"}`;
    return m;
  };
  const out = {};
  for (const exact of [true, false]) {
    const box = document.createElement("div");
    box.style.width = "400px";
    document.body.appendChild(box);
    const v = await showAvatar(box, avatar.slice(0), { exactSkin: exact });
    v.renderer.setAnimationLoop(null);
    const ref = await parse(frames.slice(0));
    const mixer = new THREE.AnimationMixer(ref.scene);
    mixer.clipAction(ref.animations[0]).play();
    v.scene.add(ref.scene);
    const own = positions(exact ? exactSkinShader(v.skinSets) : null);
    const plain = positions(null);
    const size = v.renderer.getDrawingBufferSize(new THREE.Vector2());
    const target = new THREE.WebGLRenderTarget(size.x, size.y, { type: THREE.FloatType });
    const draw = (root, material) => {
      v.root.visible = root === v.root;
      ref.scene.visible = root === ref.scene;
      v.scene.overrideMaterial = material;
      v.scene.background = null;
      v.renderer.setClearColor(0x000000, 0);
      v.renderer.setRenderTarget(target);
      v.renderer.clear();
      v.renderer.render(v.scene, v.camera);
      const px = new Float32Array(size.x * size.y * 4);
      v.renderer.readRenderTargetPixels(target, 0, 0, size.x, size.y, px);
      v.renderer.setRenderTarget(null);
      return px;
    };
    const rows = [];
    for (const k of ks) {
      // just past frame k's key: its STEP key is taken whatever the rounding of the times
      // (float32 in the file), and the avatar moves a thousandth of a frame
      const t = (k + 1e-3) / fps;
      v.setTime(t);
      mixer.setTime(t);
      v.scene.updateMatrixWorld(true);
      const a = draw(v.root, own);
      const b = draw(ref.scene, plain);
      const d = [];
      let edges = 0;
      for (let i = 0; i < a.length; i += 4) {
        if (a[i + 3] < 0.5 || b[i + 3] < 0.5) continue;
        const e = Math.hypot(a[i] - b[i], a[i + 1] - b[i + 1], a[i + 2] - b[i + 2]);
        if (e > 0.05) edges++; else d.push(e * 1000);
      }
      d.sort((x, y) => x - y);
      const q = (f) => d[Math.min(d.length - 1, Math.floor(f * d.length))];
      rows.push({ frame: k, pixels: d.length, edges, p50_mm: q(0.5), p95_mm: q(0.95),
                  p99_mm: q(0.99),
                  max_mm: d[d.length - 1] });
    }
    out[exact ? "exact" : "top4"] = { sets: v.skinSets, rows };
    box.remove();
  }
  return out;
}
"""


def test_the_viewer_shows_the_exact_skin(open_page, client, tmp_path):
    """The viewer's skin sums every influence set (anny's 9 per vertex, three sets of four):
    posed at a capture frame it covers the pixels of frames.glb's mesh of that frame; with
    three.js's first four influences only it does not. The job of the first test has no
    clothed offsets and no refinement, so its frames.glb is exactly the skinned body."""
    job_id = made.get("job") or pytest.skip("needs the job of test_upload_watch_view_download")
    p = open_page()
    pg = p.page
    pg.goto(f"/jobs/{job_id}")
    pg.wait_for_selector("#viewer[data-state=ready]", timeout=60_000)
    got = pg.evaluate(SKIN_JS, [job_id, [0.2, 0.8]])
    exact, top4 = got["exact"], got["top4"]
    print("viewer skin vs frames.glb:", json.dumps(got))
    assert exact["sets"] == 3 and top4["sets"] == 1, got
    for e in exact["rows"]:
        # the same surface up to float noise (larger where the view grazes it)
        assert e["pixels"] > 5000 and e["edges"] < 0.01 * e["pixels"], got
        assert e["p50_mm"] < 0.3 and e["p95_mm"] < 0.6 and e["p99_mm"] < 1.5, got
    p99 = {k: np.mean([r["p99_mm"] for r in got[k]["rows"]]) for k in got}
    assert p99["top4"] > 2 * p99["exact"], p99  # measured 2.7 vs 0.93 mm

    # the same on the CPU in millimetres: every set vs the first four, renormalised
    g, blob = glb_load(client, job_id, "avatar.glb", tmp_path)
    fg, fblob = glb_load(client, job_id, "frames.glb", tmp_path)
    meshes = [n.mesh for n in fg.nodes if n.mesh is not None]
    prim = g.meshes[0].primitives[0]
    worst = {"exact": 0.0, "top4": 0.0}
    for t in (len(meshes) // 10, len(meshes) // 2, len(meshes) - 1):
        world = world_matrices(g, animated_locals(g, blob, 0, t))
        ref = accessor(fg, fblob, fg.meshes[meshes[t]].primitives[0].attributes.POSITION)
        for name, sets in (("exact", None), ("top4", 1)):
            gap = np.linalg.norm(skin_sets_cpu(g, blob, prim, world, sets) - ref, axis=1)
            worst[name] = max(worst[name], float(gap.max()) * 1000)
    print("skinned vs frames.glb, worst vertex mm:", worst)
    assert worst["exact"] < 0.1 < 1.0 < worst["top4"], worst


def glb_load(client, job_id: str, name: str, tmp_path: Path):
    """An artifact .glb of the job as `tests.helpers.glb.load` reads it."""
    path = tmp_path / name
    path.write_bytes(client.get(f"/v1/jobs/{job_id}/artifacts/{name}",
                                follow_redirects=True).content)
    return load_glb(path)


def skin_sets_cpu(g, blob, prim, world, sets: int | None) -> np.ndarray:
    """glTF skinning with the first `sets` sets of four influences (all when None), their
    weights renormalised to 1 as a viewer that reads fewer sets does."""
    sk = g.skins[0]
    ibm = accessor(g, blob, sk.inverseBindMatrices).astype(np.float64)
    jm = np.stack([world[j] for j in sk.joints]) @ ibm
    a = prim.attributes
    pos = accessor(g, blob, a["POSITION"]).astype(np.float64)
    hom = np.concatenate([pos, np.ones((len(pos), 1))], 1)
    n = 0
    js, ws = [], []
    while a.get(f"JOINTS_{n}") is not None and (sets is None or n < sets):
        js.append(accessor(g, blob, a[f"JOINTS_{n}"]).astype(np.int64))
        ws.append(accessor(g, blob, a[f"WEIGHTS_{n}"]).astype(np.float64))
        n += 1
    j, w = np.concatenate(js, 1), np.concatenate(ws, 1)
    w /= w.sum(1, keepdims=True)
    out = np.zeros_like(pos)
    for k in range(j.shape[1]):
        out += w[:, k:k + 1] * np.einsum("vij,vj->vi", jm[j[:, k], :3], hom)
    return out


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
    # each a few presses after the one before (the monocular form's options in between:
    # two more presses since the wrinkles and outline_side options came)
    for sel in ("#kind", "#opt-max_frames", "#opt-consensus_shape", "#submit"):
        tab_to(pg, sel, most=12)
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


def test_a_multiview_job_shows_a_table_per_view(open_page, client, tmp_path):
    """The real Pose2Sim capture, 1 frame, up to the triangulation: the job page's per-view
    table has one row per camera, the held-out one marked, the stages not run blank."""
    capture = REAL / "multiview_pose2sim" / "Demo_SinglePerson"
    paths = [capture / "calibration" / "Calib.qca.txt",
             *sorted((capture / "videos").glob("cam*.mp4"))]
    handles = [open(q, "rb") for q in paths]
    try:
        r = client.post("/v1/jobs", files=[("files", (q.name, h)) for q, h in
                                           zip(paths, handles, strict=True)],
                        data={"options": json.dumps({"kind": "multiview", "max_frames": 1,
                                                     "held_out_view": 3,
                                                     "until": "triangulation"})})
    finally:
        for h in handles:
            h.close()
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"succeeded"}, 300)
    pv = job["metrics"]["per_view"]
    assert list(pv) == ["cam01", "cam02", "cam03", "cam04"]
    p = open_page()
    pg = p.page
    pg.goto(f"/jobs/{job['id']}")
    pg.wait_for_selector("#per-view-card:not([hidden])")
    rows = pg.query_selector_all("#per-view tbody tr")
    assert [r.get_attribute("data-view") for r in rows] == list(pv)
    cells = [[c.inner_text() for c in r.query_selector_all("td")] for r in rows]
    assert [c[0] for c in cells] == ["fit", "fit", "fit", "held out"]
    assert "held-out" in (rows[3].get_attribute("class") or "")
    assert float(cells[3][4]) == pytest.approx(pv["cam04"]["reprojection_px_median"], rel=1e-3)
    assert cells[3][1] == "–"  # no body fit yet: no silhouette IoU
    p.shot("job-multiview")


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
