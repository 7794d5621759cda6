"""The multi_person job through the service on real footage of two people (3DPW's couple
walking up and shaking hands): both found and tracked without an identity switch, one
valid animated avatar each plus the scene of both, and per-person held-out IoU over the
floors measured on this clip; the job page in a real browser shows everyone, then each
person on their own, and offers every file; a video with nobody in it is refused."""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import pytest

from tests.helpers.browser import chromium
from tests.servers import REAL, wait_state
from tests.service.test_jobs import submit
from tests.worker.export.test_gltf import load
from worker.export import validate

pytestmark = pytest.mark.real

CLIP = REAL / "clips_3dpw" / "multi_person_demo.mp4"
# FBX (Blender, the slowest export) is left to the one-person format tests: it is the
# same writer (`worker.stages.export.extra_formats`); the people's BVH and VRM are read back
OPTIONS = {"kind": "multi_person", "max_frames": 8, "texture_size": 512,
           "formats": ["glb", "bvh", "vrm"]}
# Measured on this 2-core machine with OPTIONS (`doppel run`, README's multi_person job):
# held-out IoU per person 0.910 and 0.924 (0.896 and 0.891 before the joint fit and its
# refit); soles 8.5 and -11.2 mm from the shared floor; 8 of 8 frames found for both.
FLOORS = {"iou_held_out": 0.85, "sole_to_floor_mm": 40.0}
ARTIFACTS = {"person_0.glb", "person_1.glb", "scene.glb", "people.json", "overlay.mp4",
             "texture_0.png", "texture_1.png", "metrics.json", "keypoints.json",
             "preview.png"} | {f"person_{k}.{f}" for k in (0, 1) for f in ("bvh", "vrm")}


@pytest.fixture(scope="module")
def job(api, worker, tmp_path_factory) -> tuple[dict, dict[str, dict], Path]:
    """The one multi_person run of this module: its record, artifacts by name, and a
    folder with the files the tests read."""
    out = tmp_path_factory.mktemp("multi_person")
    with httpx.Client(base_url=api.url, timeout=60) as c:
        r = submit(c, CLIP, options=OPTIONS)
        assert r.status_code == 202, r.text
        done = wait_state(c, r.json()["id"], {"succeeded"}, 1500)
        arts = {a["name"]: a for a in
                c.get(f"/v1/jobs/{done['id']}/artifacts").json()["items"]}
        for name in ("person_0.glb", "person_1.glb", "scene.glb", "metrics.json",
                     "people.json", "person_0.bvh", "person_0.vrm"):
            if name in arts:
                (out / name).write_bytes(c.get(arts[name]["url"]).content)
    return done, arts, out


def test_two_people_through_the_service(job):
    done, arts, out = job
    assert ARTIFACTS <= set(arts), sorted(arts)
    names = ("person_0.glb", "person_1.glb", "scene.glb", "metrics.json", "people.json",
             "person_0.bvh", "person_0.vrm")
    files = {name: out / name for name in names}
    metrics = json.loads(files["metrics.json"].read_text())

    per = metrics["perception"]
    assert per["people"] == 2 and per["people_left_out"] == 0
    assert per["identity_switches_by_colour"] == 0
    assert all(p["frames_found"] == 8 for p in per["per_person"]), per["per_person"]

    if validate.available():
        for name in ("person_0.glb", "person_1.glb", "scene.glb"):
            assert validate.summary(validate.validate(files[name]))["errors"] == 0, name
    scene, _ = load(files["scene.glb"])
    assert [m.name for m in scene.meshes] == ["person_0", "person_1"]
    assert len(scene.skins) == 2 and len(scene.animations) == 1
    one, _ = load(files["person_0.glb"])
    assert len(one.meshes) == 1 and len(one.skins) == 1
    # a person's BVH and VRM (issue 20), read back by a BVH parser and the validator
    from tests.service.test_formats import check_person_files

    people = json.loads(files["people.json"].read_text())["people"]
    check_person_files(out, 0, people[0], ("bvh", "vrm"))

    # one floor: nobody's soles far off it after the slide
    for p in metrics["body_fit"]["per_person"]:
        assert abs(p["sole_to_floor_mm_after"]) < FLOORS["sole_to_floor_mm"], p
    cs = metrics["consensus_shape"]["per_person"]
    for p in cs:
        assert p["held_out_frames"] and p["iou_held_out"] >= FLOORS["iou_held_out"], cs
    assert len(metrics["texture"]["per_person"]) == 2
    assert done["metrics"]["iou_held_out"] == pytest.approx(min(p["iou_held_out"] for p in cs),
                                                           abs=1e-4)


def test_the_job_page_shows_everyone_and_each_person(job, api):
    """Chromium on the job page: the viewer starts on the scene with both people, the
    picker swaps in each person's own avatar (fewer vertices, still animated) and back, and
    every artifact has its download button."""
    done, arts, _ = job
    with chromium() as browser:
        page = browser.new_page()
        errors: list[str] = []
        page.on("console", lambda m: m.type == "error" and errors.append(m.text))
        page.on("pageerror", lambda e: errors.append(f"uncaught: {e}"))
        page.goto(f"{api.url}/jobs/{done['id']}")
        page.wait_for_selector('#viewer[data-state="ready"]', timeout=90_000)
        picker = page.eval_on_selector_all(
            "#person-picker button", "bs => bs.map(b => [b.dataset.artifact, "
            "b.textContent, b.getAttribute('aria-pressed')])")
        assert picker == [["scene.glb", "Everyone", "true"],
                          ["person_0.glb", "Person 1", "false"],
                          ["person_1.glb", "Person 2", "false"]], picker

        def shown() -> tuple[str, int, bool]:
            page.wait_for_selector('#viewer[data-state="ready"]', timeout=60_000)
            return page.evaluate("() => { const b = document.querySelector('#viewer');"
                                 " return [b.dataset.artifact, b.viewer.vertices,"
                                 " b.viewer.hasAnimation]; }")

        scene = shown()
        assert scene[0] == "scene.glb" and scene[2]
        counts = []
        for name in ("person_0.glb", "person_1.glb"):
            page.click(f'#person-picker button[data-artifact="{name}"]')
            page.wait_for_selector(f'#viewer[data-artifact="{name}"][data-state="ready"]',
                                   timeout=60_000)
            one = shown()
            assert one[0] == name and one[2], one
            assert page.get_attribute(f'#person-picker button[data-artifact="{name}"]',
                                      "aria-pressed") == "true"
            counts.append(one[1])
        assert sum(counts) == scene[1] and all(c > 0 for c in counts), (counts, scene)
        page.click("#play")  # the controls act on the person now shown
        assert page.get_attribute("#play", "aria-pressed") == "true"
        page.click('#person-picker button[data-artifact="scene.glb"]')
        page.wait_for_selector('#viewer[data-artifact="scene.glb"][data-state="ready"]',
                               timeout=60_000)
        assert shown()[1] == scene[1]
        offered = page.eval_on_selector_all("button.download",
                                            "bs => bs.map(b => b.dataset.artifact)")
        assert sorted(offered) == sorted(arts), offered
    assert not errors, errors


def test_nobody_in_view_is_no_person(client, clips):
    r = submit(client, clips["no_person"], options={"kind": "multi_person", "max_frames": 8})
    assert r.status_code == 202, r.text
    job = wait_state(client, r.json()["id"], {"failed"}, 600)
    assert job["error"]["code"] == "no_person", job["error"]
