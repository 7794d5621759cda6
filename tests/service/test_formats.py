"""Every export format from one real job (the self-rotation clip, 4 frames, 512 px texture),
read back by real tools: Blender imports avatar.glb (issue 19, item 6), avatar.fbx,
motion.bvh and the Mixamo re-rig's FBX, the PyPI BVH parser reads motion.bvh,
@pixiv/three-vrm loads avatar.vrm in the real browser; numbers against the job's own
frames.glb and body.json. And the options' refusals.
"""

from __future__ import annotations

import json
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.helpers.browser import chromium
from tests.helpers.glb import (
    accessor,
    animated_locals,
    avatar_from_export,
    load,
    skin_cpu,
    world_matrices,
)
from tests.helpers.jobs import submit
from tests.helpers.mixamo import MIXAMO_PARENTS, mixamo_parents
from tests.servers import ROOT, wait_state
from worker.export import blender, gltf, validate
from worker.export.bvh import BVH_UNITS_PER_METRE
from worker.export.gltf import points_to_gltf

pytestmark = pytest.mark.real

FORMATS = ["glb", "fbx", "bvh", "vrm"]
OPTIONS = {"kind": "monocular", "max_frames": 4, "texture_size": 512, "formats": FORMATS}
READBACK = ROOT / "tests" / "helpers" / "blender_readback.py"
THREE = ROOT / "service" / "web" / "vendor" / "three"
THREE_VRM = ROOT / "tools" / "vrm" / "node_modules" / "@pixiv" / "three-vrm" / "lib"


@pytest.fixture(scope="module")
def job(api, worker, clips, tmp_path_factory) -> tuple[dict, dict[str, dict], Path]:
    """The job, its artifacts by name and a folder holding every one of them."""
    out = tmp_path_factory.mktemp("formats")
    with httpx.Client(base_url=api.url, timeout=60) as c:
        r = submit(c, clips["real"], options=OPTIONS)
        assert r.status_code == 202, r.text
        done = wait_state(c, r.json()["id"], {"succeeded"}, 900)
        arts = {a["name"]: a for a in
                c.get(f"/v1/jobs/{done['id']}/artifacts").json()["items"]}
        for name, a in arts.items():
            (out / name).write_bytes(c.get(a["url"]).content)
    return done, arts, out


def test_every_format_is_an_artifact(job):
    done, arts, out = job
    media = {"avatar.glb": "model/gltf-binary", "avatar.fbx": "application/octet-stream",
             "motion.bvh": "text/plain", "avatar.vrm": "model/gltf-binary"}
    for name, mt in media.items():
        assert arts[name]["media_type"] == mt and arts[name]["size"] > 0, name
    e = json.loads((out / "metrics.json").read_text())["export"]
    assert e["formats"] == FORMATS and e["skeleton"] == "anny"
    assert set(e["wall_s"]) >= {"avatar.fbx", "motion.bvh", "avatar.vrm"}
    if validate.available():
        for name in ("avatar.glb", "frames.glb", "avatar.vrm"):
            assert validate.summary(validate.validate(out / name))["errors"] == 0, name
    assert not done["warnings"]


@pytest.mark.skipif(not blender.available(), reason="Blender missing (scripts/setup.sh)")
def test_blender_opens_the_avatar_and_the_fbx(job):
    """Issue 19 item 6 and the FBX: 104 bones, the skinned mesh, the texture on its
    material, the captured frames as an action; posed at capture frame k the vertices land
    on frames.glb's frame k (up to the frame refinement's own offsets)."""
    _, _, out = job
    body = json.loads((out / "body.json").read_text())
    T = int(body["frames"])
    rb_path = out / "readback.npz"
    blender.run_script(READBACK, [rb_path, body["fps"], T, ",".join(map(str, range(T))),
                                  out / "avatar.glb", out / "avatar.fbx"])
    rb = np.load(rb_path)
    g, blob = load(out / "avatar.glb")
    fg, fblob = load(out / "frames.glb")
    frame_meshes = [n.mesh for n in fg.nodes if n.mesh is not None]
    prim = g.meshes[0].primitives[0]
    labels = body["bones"]["labels"]
    for i, name in enumerate(("avatar.glb", "avatar.fbx")):
        assert list(rb[f"{i}_bones"]) == labels and len(labels) == 104
        assert rb[f"{i}_parents"].tolist() == body["bones"]["parents"]
        groups = set(rb[f"{i}_groups"])
        assert groups <= set(labels) and len(groups) >= 103, (name, len(groups))
        w = rb[f"{i}_weights"]
        np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-4)
        assert (w > 0).sum(1).max() == 9  # every influence kept, not just four
        assert list(rb[f"{i}_modifiers"]) == ["ARMATURE"]
        assert [512, 512] in rb[f"{i}_image_sizes"].tolist(), name  # the FBX embeds it
        assert rb[f"{i}_fps"] == pytest.approx(body["fps"], rel=1e-6)
        first, last = rb[f"{i}_frame_range"]
        assert last > first, name  # T keys spread over the action
        ours = accessor(g, blob, prim.attributes.POSITION)
        assert np.abs(rb[f"{i}_rest"] - ours).max() < 1e-5  # same vertices, same order
        for t in range(T):
            skinned = skin_cpu(g, blob, prim, 0, world_matrices(g, animated_locals(g, blob,
                                                                                   0, t)))
            exact = np.linalg.norm(rb[f"{i}_posed"][t] - skinned, axis=1)
            assert exact.max() < 1e-4, (name, t, exact.max())  # as imported, no bone lost
            ref = accessor(fg, fblob, fg.meshes[frame_meshes[t]].primitives[0].attributes
                           .POSITION)
            gap = np.linalg.norm(rb[f"{i}_posed"][t] - ref, axis=1) * 1e3
            # measured 0.4-1.2 mm mean, p95 2.4-7.4 mm: the refinement's offsets
            assert gap.mean() < 3.0 and np.percentile(gap, 95) < 12.0, (
                name, t, gap.mean(), np.percentile(gap, 95))


def test_bvh_replays_the_fitted_joints(job):
    from tests.worker.export.test_formats import bvh, bvh_joint_positions

    _, _, out = job
    body = json.loads((out / "body.json").read_text())
    mocap = bvh.Bvh((out / "motion.bvh").read_text())
    labels = body["bones"]["labels"]
    poses = np.asarray(body["bone_poses"]["value"])
    assert mocap.get_joints_names() == labels and mocap.nframes == len(poses)
    assert mocap.frame_time == pytest.approx(1.0 / body["fps"], rel=1e-6)
    worst = 0.0
    for t in range(len(poses)):
        pos = bvh_joint_positions(mocap, t)
        got = np.array([pos[n] for n in labels]) / BVH_UNITS_PER_METRE
        worst = max(worst, float(np.linalg.norm(got - points_to_gltf(poses[t, :, :3, 3]),
                                                axis=1).max()))
    assert worst < 1e-3, worst


@pytest.mark.skipif(not blender.available(), reason="Blender missing (scripts/setup.sh)")
def test_blender_replays_the_bvh(job):
    """Blender's BVH importer (default options) reads motion.bvh: at each frame its bones'
    heads are the fitted joints of body.json (measured 0.0006 mm mean, 0.0011 mm worst)."""
    _, _, out = job
    body = json.loads((out / "body.json").read_text())
    T = int(body["frames"])
    rb_path = out / "bvh_readback.npz"
    blender.run_script(READBACK, [rb_path, body["fps"], T, ",".join(map(str, range(T))),
                                  out / "motion.bvh"])
    rb = np.load(rb_path)
    labels = body["bones"]["labels"]
    names = list(rb["0_bones"])
    assert sorted(names) == sorted(labels)
    got = rb["0_heads"][:, [names.index(n) for n in labels]] / BVH_UNITS_PER_METRE
    poses = np.asarray(body["bone_poses"]["value"])
    want = points_to_gltf(poses[..., :3, 3].reshape(-1, 3)).reshape(got.shape)
    assert np.linalg.norm(got - want, axis=-1).max() < 1e-3


@pytest.fixture(scope="module")
def mixamo(job):
    """The job's avatar (rebuilt from its avatar.glb and body.json) and its Mixamo re-rig."""
    from worker.body.mixamo import to_mixamo

    _, _, out = job
    av = avatar_from_export(out / "avatar.glb", out / "body.json")
    return av, to_mixamo(av)


def test_mixamo_skeleton_replays_the_capture(mixamo, tmp_path):
    """The captured motion on Mixamo's skeleton (re-rigged from what the job wrote) lands on
    the default rig's surface; its .glb and .vrm pass the Khronos validator."""
    from worker.export import vrm

    av, mx = mixamo
    assert mixamo_parents(mx.bone_labels, mx.bone_parents.tolist()) == MIXAMO_PARENTS
    gap = np.linalg.norm(mx.posed() - av.posed(), axis=-1) * 1e3
    # measured 1.16 mm mean, p95 4.6 mm
    assert gap.mean() < 2.5 and np.percentile(gap, 95) < 8.0, (gap.mean(),
                                                              np.percentile(gap, 95))
    if validate.available():
        for path in (gltf.write_avatar_glb(mx, tmp_path / "mixamo.glb"),
                     vrm.write_vrm(mx, tmp_path / "mixamo.vrm")):
            assert validate.summary(validate.validate(path))["errors"] == 0, path.name


@pytest.mark.skipif(not blender.available(), reason="Blender missing (scripts/setup.sh)")
def test_blender_replays_the_mixamo_fbx(job, mixamo, tmp_path):
    """The Mixamo-skeleton FBX the worker writes (`blender.glb_to_fbx` of the re-rig's
    .glb), read back by Blender's own FBX importer with its default options: no bone
    joined to its parent (a joined bone drops its location keys), the skin's replay as
    our glTF skinning of the same .glb, and on the default rig's surface and frames.glb
    within millimetres."""
    _, _, out = job
    av, mx = mixamo
    T = mx.num_frames
    glb = gltf.write_avatar_glb(mx, tmp_path / "mixamo.glb")
    fbx = blender.glb_to_fbx(glb, tmp_path / "mixamo.fbx", mx.fps)
    rb_path = tmp_path / "readback.npz"
    blender.run_script(READBACK, [rb_path, mx.fps, T, ",".join(map(str, range(T))), fbx])
    rb = np.load(rb_path)
    assert list(rb["0_bones"]) == mx.bone_labels and not rb["0_connected"].any()
    g, blob = load(glb)
    prim = g.meshes[0].primitives[0]
    fg, fblob = load(out / "frames.glb")
    frame_meshes = [n.mesh for n in fg.nodes if n.mesh is not None]
    default = points_to_gltf(av.posed().reshape(-1, 3)).reshape(T, -1, 3)
    gap, fgap = [], []
    for t in range(T):
        posed = rb["0_posed"][t]
        ours = skin_cpu(g, blob, prim, 0, world_matrices(g, animated_locals(g, blob, 0, t)))
        assert np.linalg.norm(posed - ours, axis=1).max() < 1e-4, t  # measured 0.001 mm
        gap.append(np.linalg.norm(posed - default[t], axis=1) * 1e3)
        ref = accessor(fg, fblob, fg.meshes[frame_meshes[t]].primitives[0].attributes
                       .POSITION)
        fgap.append(np.linalg.norm(posed - ref, axis=1) * 1e3)
    gap, fgap = np.concatenate(gap), np.concatenate(fgap)
    # measured (4 frames): vs the default rig 1.16 mm mean, p95 4.5; vs frames.glb (its
    # refinement too) 1.69, p95 7.1; before glb_to_fbx tilted the bones Blender joined 28
    # of them and replayed 13 mm mean, 124 mm worst (27 frames)
    assert gap.mean() < 2.5 and np.percentile(gap, 95) < 8.0, (gap.mean(),
                                                              np.percentile(gap, 95))
    assert fgap.mean() < 3.5 and np.percentile(fgap, 95) < 12.0, (fgap.mean(),
                                                                 np.percentile(fgap, 95))


VRM_PAGE = """<!doctype html><html><head><script type="importmap">
{"imports": {"three": "/three/build/three.module.js", "three/addons/": "/three/examples/jsm/",
             "@pixiv/three-vrm": "/three-vrm/three-vrm.module.js"}}
</script><script type="module">
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { VRMLoaderPlugin } from "@pixiv/three-vrm";
const loader = new GLTFLoader();
loader.register((parser) => new VRMLoaderPlugin(parser));
const plain = new GLTFLoader();

// world vertices of the scene's skinned mesh (three's skinning: JOINTS_0 / WEIGHTS_0)
function skinned(scene) {
  scene.updateMatrixWorld(true);
  let mesh = null;
  scene.traverse((o) => { if (o.isSkinnedMesh && !mesh) mesh = o; });
  const v = new THREE.Vector3(), out = [];
  for (let i = 0; i < mesh.geometry.attributes.position.count; i++) {
    mesh.getVertexPosition(i, v);
    v.applyMatrix4(mesh.matrixWorld);
    out.push(v.x, v.y, v.z);
  }
  return out;
}

// the "capture" clip at each of its keys
function replay(gltf, frames, fps) {
  const mixer = new THREE.AnimationMixer(gltf.scene);
  mixer.clipAction(gltf.animations.find((a) => a.name === "capture")).play();
  return Array.from({length: frames}, (_, k) => {
    mixer.setTime(k / fps);
    return skinned(gltf.scene);
  });
}

const params = new URLSearchParams(location.search);
const frames = Number(params.get("frames")), fps = Number(params.get("fps"));
const files = [loader.loadAsync("/avatar.vrm"), plain.loadAsync("/avatar.glb")];
Promise.all(files).then(([gltf, glb]) => {
  const vrm = gltf.userData.vrm;
  const names = Object.keys(vrm.humanoid.humanBones);
  const found = names.filter((n) => vrm.humanoid.getRawBoneNode(n));
  const normalized = names.filter((n) => vrm.humanoid.getNormalizedBoneNode(n));
  gltf.scene.updateMatrixWorld(true);
  const rest = {};  // every humanoid bone's world position at rest
  for (const n of found) {
    rest[n] = vrm.humanoid.getRawBoneNode(n).getWorldPosition(new THREE.Vector3()).toArray();
  }
  const restSurface = skinned(gltf.scene);
  window.result = {meta: vrm.meta.metaVersion, license: vrm.meta.licenseUrl,
                   bones: names, found, normalized, three: THREE.REVISION,
                   lookAt: !!vrm.lookAt, expressions: vrm.expressionManager
                     ? vrm.expressionManager.expressions.length : -1,
                   rest, restMinY: Math.min(...restSurface.filter((_, i) => i % 3 === 1)),
                   vrmFrames: replay(gltf, frames, fps), glbFrames: replay(glb, frames, fps)};
}).catch((e) => { window.result = {error: String(e)}; });
</script></head><body></body></html>"""


def _elevation_deg(rest: dict, a: str, b: str) -> tuple[float, float]:
    """(degrees above the horizontal, degrees off the X axis) of bone a -> bone b at rest."""
    d = np.asarray(rest[b]) - np.asarray(rest[a])
    d /= np.linalg.norm(d)
    return float(np.degrees(np.arcsin(d[1]))), float(np.degrees(np.arccos(abs(d[0]))))


def test_three_vrm_loads_the_vrm(job):
    """@pixiv/three-vrm (npm) in the web tests' real Chromium finds VRM 1.0, its licence
    and every humanoid bone; at rest the avatar stands in VRM's T-pose (arms along X,
    soles at Y = 0), and the capture played by three.js moves the .vrm's surface as it
    moves avatar.glb's (A-pose rest)."""
    if not THREE_VRM.is_dir():
        pytest.skip("tools/vrm missing (scripts/setup.sh)")
    _, _, out = job
    body = json.loads((out / "body.json").read_text())
    files = {"/avatar.vrm": out / "avatar.vrm", "/avatar.glb": out / "avatar.glb"}

    def serve(route) -> None:
        path = route.request.url.split("//", 1)[1].split("/", 1)[1]
        path = "/" + path.split("?", 1)[0]
        if path == "/":
            return route.fulfill(body=VRM_PAGE, content_type="text/html")
        if path in files:
            return route.fulfill(body=files[path].read_bytes(),
                                 content_type="model/gltf-binary")
        for prefix, root in (("/three-vrm/", THREE_VRM), ("/three/", THREE)):
            if path.startswith(prefix):
                return route.fulfill(body=(root / path[len(prefix):]).read_bytes(),
                                     content_type="text/javascript")
        return route.fulfill(status=404, body="")

    with chromium() as browser:
        page = browser.new_page()
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.route("http://vrm.test/**", serve)
        page.goto(f"http://vrm.test/?frames={body['frames']}&fps={body['fps']}")
        page.wait_for_function("window.result !== undefined", timeout=120_000)
        res = page.evaluate("window.result")
    assert "error" not in res and not errors, (res.get("error"), errors)
    assert res["meta"] == "1" and res["license"] == "https://vrm.dev/licenses/1.0/"
    from worker.export.vrm import ANNY_BONES, REQUIRED

    assert set(res["found"]) == set(res["bones"]) == set(ANNY_BONES) >= set(REQUIRED)
    assert set(res["normalized"]) == set(res["bones"])  # its normalised rig is built
    assert res["lookAt"] and res["expressions"] == 0

    rest = res["rest"]
    for side in ("left", "right"):
        for a, b in (("UpperArm", "LowerArm"), ("LowerArm", "Hand"),
                     ("Hand", "MiddleProximal")):
            up, off_x = _elevation_deg(rest, side + a, side + b)
            assert abs(up) < 0.5 and off_x < 0.5, (side, a, up, off_x)  # measured 0.00
        up, _ = _elevation_deg(rest, side + "UpperLeg", side + "LowerLeg")
        assert up < -89.5, (side, up)
    assert np.sign(rest["leftHand"][0]) == 1 and np.sign(rest["rightHand"][0]) == -1
    assert abs(res["restMinY"]) < 1e-4  # grounded
    vrm_frames, glb_frames = (np.asarray(res[k]).reshape(int(body["frames"]), -1, 3)
                              for k in ("vrmFrames", "glbFrames"))
    gap = np.linalg.norm(vrm_frames - glb_frames, axis=-1) * 1e3
    # skins blend across bones that turned at rest (armpits, elbows, knuckles): measured
    # on a synthetic bending body 0.38 mm mean, p95 2.2
    assert gap.mean() < 1.0 and np.percentile(gap, 95) < 5.0, (
        gap.mean(), np.percentile(gap, 95), gap.max())


def test_job_page_offers_every_format(job, api):
    """The job page lists the four formats first, each with the tools that open it."""
    done, arts, _ = job
    with chromium() as browser:
        page = browser.new_page()
        page.goto(f"{api.url}/jobs/{done['id']}")
        page.wait_for_selector('button[data-artifact="avatar.vrm"]', timeout=60_000)
        order = page.eval_on_selector_all("button.download",
                                          "bs => bs.map(b => b.dataset.artifact)")
        notes = page.eval_on_selector_all(
            ".format-note", "ns => ns.map(n => [n.dataset.format, n.textContent])")
    formats = ["avatar.glb", "avatar.fbx", "motion.bvh", "avatar.vrm"]
    assert order[:4] == formats and sorted(order) == sorted(arts)
    notes = dict(notes)
    assert list(notes) == formats
    assert "Unity" in notes["avatar.fbx"] and "Blender" in notes["motion.bvh"]
    assert "VRM 1.0" in notes["avatar.vrm"]


def check_person_files(folder: Path, k: int, body: dict,
                       formats: tuple[str, ...] = ("fbx", "bvh", "vrm")) -> None:
    """A multi_person job's files of person k (person_<k>.glb and those of `formats` in
    `folder`; body: the person's record in people.json) read back by the tools of this
    module: the PyPI BVH parser against the fitted joints, Blender's FBX importer against
    our skinning of person_<k>.glb, the Khronos validator and VRMC_vrm's humanoid."""
    from tests.worker.export.test_formats import bvh, bvh_joint_positions
    from worker.export.vrm import ANNY_BONES

    labels = body["bones"]["labels"]
    poses = np.asarray(body["bone_poses"]["value"])
    T = len(poses)
    if "bvh" in formats:
        mocap = bvh.Bvh((folder / f"person_{k}.bvh").read_text())
        assert mocap.get_joints_names() == labels and mocap.nframes == T
        for t in range(T):
            pos = bvh_joint_positions(mocap, t)
            got = np.array([pos[n] for n in labels]) / BVH_UNITS_PER_METRE
            assert np.linalg.norm(got - points_to_gltf(poses[t, :, :3, 3]),
                                  axis=1).max() < 1e-3

    glb = folder / f"person_{k}.glb"
    if "fbx" in formats and blender.available():
        rb_path = folder / f"readback_{k}.npz"
        blender.run_script(READBACK, [rb_path, body["fps"], T, ",".join(map(str, range(T))),
                                      folder / f"person_{k}.fbx"])
        rb = np.load(rb_path)
        assert list(rb["0_bones"]) == labels and not rb["0_connected"].any()
        g, blob = load(glb)
        prim = g.meshes[0].primitives[0]
        for t in range(T):
            ours = skin_cpu(g, blob, prim, 0, world_matrices(g, animated_locals(g, blob, 0,
                                                                                t)))
            assert np.linalg.norm(rb["0_posed"][t] - ours, axis=1).max() < 1e-4, (k, t)

    if "vrm" not in formats:
        return
    vrm_path = folder / f"person_{k}.vrm"
    g, _ = load(vrm_path)
    bones = g.extensions["VRMC_vrm"]["humanoid"]["humanBones"]
    assert {b: g.nodes[v["node"]]["name"] for b, v in bones.items()} == ANNY_BONES
    if validate.available():
        assert validate.summary(validate.validate(vrm_path))["errors"] == 0


@pytest.mark.parametrize("options, field", [
    ({"kind": "monocular", "formats": ["obj"]}, "options.formats.0"),
    ({"kind": "monocular", "formats": ["fbx", "fbx"]}, "options.formats"),
    ({"kind": "monocular", "formats": []}, "options.formats"),
    ({"kind": "image", "skeleton": "smpl"}, "options.skeleton"),
    ({"kind": "multi_person", "skeleton": "smpl"}, "options.skeleton"),
])
def test_formats_that_cannot_be_made_are_refused(client, clips, options, field):
    r = submit(client, clips["real"], options=options)
    assert r.status_code == 422, r.text
    err = r.json()["error"]
    assert err["code"] == "invalid_options" and err["field"] == field, err
