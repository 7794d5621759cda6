"""Benchmark case generation: rendered footage as a user would upload it, plus ground truth.

`generate(out_dir, preset, seed)` writes one folder per case:

    <case>/case.json             what the case is, its clips, inputs and ground truth layout
    <case>/input/...             MP4 videos (mp4v) / PNG images / calibration.json
    <case>/gt[/<clip>]/cameras.json        {"units", "convention", "cameras": [...]}
                       meshes/frame_XXXX.ply   clothed surface (all people), metres
                       naked/frame_XXXX.ply    naked anny bodies (all people), metres
                       joints3d.npy            (T, J, 3) anny bone heads, metres
                                               ((P, T, J, 3) with P > 1 people)
                       keypoints3d.npy         (T, 23, 3) COCO-17 + 6 feet ((P, T, 23, 3))
                       masks[/<camera>]/frame_XXXX.png   0 background, 255 person
                                               (person index + 1 with several people)

World frame: anny's (metres, Z up, floor at z = 0). Cameras: OpenCV pinhole (see
`worker.render.camera`). Everything is deterministic from the seed.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from worker.bench import appearance as A
from worker.bench import motion as Mo
from worker.bench import subjects as S
from worker.render.camera import Camera, look_at_camera
from worker.render.raster import rasterize

CASES = ("self_rotation", "walking", "multiview", "two_people", "part_closeups",
         "single_images")


@dataclass(frozen=True)
class Preset:
    """Image size (width, height) in pixels, frame counts and view counts."""

    size: tuple[int, int]
    frames: int
    fps: int
    views: int
    seq_frames: int
    images: int
    closeup_size: tuple[int, int]


PRESETS = {
    "small": Preset((256, 384), 12, 12, 4, 4, 2, (256, 256)),
    "full": Preset((608, 1080), 96, 24, 8, 24, 4, (720, 720)),
}


def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY: vertices (V, 3) float32 metres, faces (F, 3) int32."""
    v = np.asarray(vertices, dtype="<f4").reshape(-1, 3)
    f = np.asarray(faces, dtype="<i4").reshape(-1, 3)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment units metres\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(rec.tobytes())


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a PLY written by `write_ply`: (vertices (V, 3) float32, faces (F, 3) int32)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode("ascii").split("\n")
    nv = int(next(x for x in head if x.startswith("element vertex")).split()[-1])
    nf = int(next(x for x in head if x.startswith("element face")).split()[-1])
    v = np.frombuffer(data, dtype="<f4", count=nv * 3, offset=end).reshape(nv, 3)
    rec = np.frombuffer(data, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=nf,
                        offset=end + nv * 12)
    return v.copy(), rec["i"].copy()


def cameras_json(cams: dict[str, Camera]) -> dict:
    """Calibration document (our own format) for named cameras."""
    return {
        "units": {"K": "pixels", "t": "metres", "width": "pixels", "height": "pixels",
                  "world": "metres"},
        "convention": "OpenCV pinhole: x_cam = R @ x_world + t; x right, y down, z forward; "
                      "pixel centres at integer coordinates; dist = [k1, k2, p1, p2, k3]",
        "world": "anny: Z up, floor z = 0, subjects' front -Y at yaw 0",
        "cameras": [c.to_dict(n) for n, c in cams.items()],
    }


@dataclass
class _Person:
    tpl: S.ClothedTemplate
    frames: list[S.Frame]


def _rig() -> Mo.Rig:
    m = S.body_model()
    return Mo.Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))


def _person(subject: S.Subject, poses: np.ndarray, seed: int) -> _Person:
    """Pose a subject with feet on the floor (rest A-pose lowest point at z = 0)."""
    tpl = S.build_template(subject, seed)
    rig = Mo.Rig(S.body_model().bone_labels, np.zeros((len(S.body_model().bone_labels), 3)))
    lift = -tpl.pose(rig.identity(1))[0].naked[:, 2].min()
    poses = np.array(poses, dtype=np.float64, copy=True)
    poses[:, 0, 2, 3] += lift
    return _Person(tpl, tpl.pose(poses))


def _rig_with_heads(subject: S.Subject) -> Mo.Rig:
    tpl = S.build_template(subject)
    m = S.body_model()
    import torch

    with torch.no_grad():
        out = m(phenotype_kwargs=tpl.phenotype)
    return Mo.Rig(m.bone_labels, out["rest_bone_poses"][0, :, :3, 3].numpy())


def _scene(people: list[_Person], t: int) -> tuple[np.ndarray, ...]:
    """Union mesh of all people at frame t: vertices, faces, rest points, materials, owner."""
    vs, fs, rs, ms, ws = [], [], [], [], []
    base = 0
    for i, p in enumerate(people):
        fr = p.frames[t]
        vs.append(fr.clothed)
        fs.append(fr.faces + base)
        rs.append(p.tpl.rest_clothed)
        ms.append(p.tpl.face_material)
        ws.append(np.full(len(fr.faces), i))
        base += len(fr.clothed)
    return (np.concatenate(vs), np.concatenate(fs), np.concatenate(rs), np.concatenate(ms),
            np.concatenate(ws))


def _render(people: list[_Person], t: int, cam: Camera, bg: np.ndarray, light: A.Lighting,
            noise_seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Frame t seen by cam: (RGB uint8 (H, W, 3), mask uint8 (H, W))."""
    v, f, r, mat, who = _scene(people, t)
    frags = rasterize(v, f, cam)
    col = A.shade(frags, people[0].tpl, v, f, cam, light, r, mat, who,
                  [p.tpl for p in people])
    img = A.finish(np.where(frags.mask[..., None], col, bg), noise_seed)
    mask = np.zeros(frags.mask.shape, np.uint8)
    if len(people) == 1:
        mask[frags.mask] = 255
    else:
        mask[frags.mask] = (who[frags.face_id[frags.mask]] + 1).astype(np.uint8)
    return img, mask


def _write_video(path: Path, frames: list[np.ndarray], fps: int) -> None:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        raise RuntimeError(f"cannot open video writer for {path}")
    for fr in frames:
        vw.write(cv2.cvtColor(fr, cv2.COLOR_RGB2BGR))
    vw.release()


def _write_gt(gt: Path, people: list[_Person], cams: dict[str, Camera],
              masks: dict[str, list[np.ndarray]]) -> None:
    (gt / "meshes").mkdir(parents=True, exist_ok=True)
    (gt / "naked").mkdir(parents=True, exist_ok=True)
    T = len(people[0].frames)
    body_faces = people[0].tpl.body_faces
    for t in range(T):
        v, f, *_ = _scene(people, t)
        write_ply(gt / "meshes" / f"frame_{t:04d}.ply", v, f)
        nv = np.concatenate([p.frames[t].naked for p in people])
        nf = np.concatenate([body_faces + i * len(p.frames[t].naked)
                             for i, p in enumerate(people)])
        write_ply(gt / "naked" / f"frame_{t:04d}.ply", nv, nf)
    joints = np.stack([np.stack([fr.joints for fr in p.frames]) for p in people])
    kps = np.stack([np.stack([fr.keypoints for fr in p.frames]) for p in people])
    if len(people) == 1:
        joints, kps = joints[0], kps[0]
    np.save(gt / "joints3d.npy", joints.astype(np.float32))
    np.save(gt / "keypoints3d.npy", kps.astype(np.float32))
    (gt / "cameras.json").write_text(json.dumps(cameras_json(cams), indent=1))
    for name, ms in masks.items():
        d = gt / "masks" if len(cams) == 1 else gt / "masks" / name
        d.mkdir(parents=True, exist_ok=True)
        for t, m in enumerate(ms):
            cv2.imwrite(str(d / f"frame_{t:04d}.png"), m)


def _clip(case_dir: Path, name: str, gt_rel: str, people: list[_Person],
          cams: dict[str, Camera], light: A.Lighting, bg_kind: str, seed: int, fps: int,
          as_images: bool = False, moment_images: bool = False) -> dict:
    """Render all frames of a clip for each camera, write inputs and ground truth."""
    inp = case_dir / "input"
    inp.mkdir(parents=True, exist_ok=True)
    T = len(people[0].frames)
    masks: dict[str, list[np.ndarray]] = {}
    inputs: list[str] = []
    for ci, (cname, cam) in enumerate(cams.items()):
        bg = A.background(bg_kind, cam.width, cam.height, seed + 17 * ci)
        imgs = []
        masks[cname] = []
        for t in range(T):
            img, m = _render(people, t, cam, bg, light, seed * 1000 + ci * 100 + t)
            imgs.append(img)
            masks[cname].append(m)
        stem = f"{name}_{cname}" if len(cams) > 1 else name
        if as_images:
            rel = f"input/{stem}.png"
            cv2.imwrite(str(case_dir / rel), cv2.cvtColor(imgs[0], cv2.COLOR_RGB2BGR))
        else:
            rel = f"input/{stem}.mp4"
            _write_video(case_dir / rel, imgs, fps)
        inputs.append(rel)
        if moment_images:
            (inp / "moment").mkdir(exist_ok=True)
            rel = f"input/moment/{cname}.png"
            cv2.imwrite(str(case_dir / rel), cv2.cvtColor(imgs[0], cv2.COLOR_RGB2BGR))
            inputs.append(rel)
    _write_gt(case_dir / gt_rel, people, cams, masks)
    ranges, base = [], 0
    for p in people:
        n = len(p.frames[0].clothed)
        ranges.append([base, base + n])
        base += n
    return {"name": name, "inputs": inputs, "gt_dir": gt_rel, "frames": T, "fps": fps,
            "cameras": list(cams), "people": [p.tpl.subject.name for p in people],
            "person_vertex_ranges": ranges, "background": bg_kind}


def _subject_json(s: S.Subject) -> dict:
    d = asdict(s)
    d["phenotype_labels"] = ["gender", "age", "muscle", "weight", "height", "proportions"]
    return d


def _cam_front(p: Preset, dist: float = 3.2, height: float = 1.0, yaw_deg: float = 0.0,
               target_z: float = 0.85, fov: float = 40.0,
               size: tuple[int, int] | None = None) -> Camera:
    w, h = size or p.size
    a = np.radians(yaw_deg)
    eye = np.array([dist * np.sin(a), -dist * np.cos(a), height])
    return look_at_camera(eye, [0.0, 0.0, target_z], w, h, fov_y_deg=fov)


def case_self_rotation(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                       rng: np.random.Generator) -> dict:
    sub = subjects[0]
    turns = 1.0 if p.frames < 48 else 2.0
    person = _person(sub, Mo.self_rotation(_rig(), p.frames, turns), seed)
    clip = _clip(out, "video", "gt", [person], {"cam": _cam_front(p)}, A.Lighting(), "wall",
                 seed, p.fps)
    return {"description": f"self-rotation in A-pose, {turns:g} turn(s), static camera",
            "subjects": [_subject_json(sub)], "clips": [clip]}


def case_walking(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                 rng: np.random.Generator) -> dict:
    sub = subjects[1 % len(subjects)]
    poses = Mo.walking(_rig_with_heads(sub), p.frames, cycles=1.0, stride_m=0.45,
                       heading_deg=90.0, start=(-0.45, 0.0, 0.0))
    person = _person(sub, poses, seed)
    cam = _cam_front(p, dist=3.6, fov=42.0)
    clip = _clip(out, "video", "gt", [person], {"cam": cam}, A.Lighting((0.8, -0.6, 1.0)),
                 "image", seed, p.fps)
    return {"description": "walking across the view with arm swing, static camera",
            "subjects": [_subject_json(sub)], "clips": [clip]}


def case_multiview(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                   rng: np.random.Generator) -> dict:
    sub = subjects[2 % len(subjects)]
    rig = _rig_with_heads(sub)
    poses = Mo.walking(rig, p.seq_frames, cycles=0.5, stride_m=0.3, heading_deg=30.0)
    person = _person(sub, poses, seed)
    cams = {}
    for i in range(p.views):
        yaw = 360.0 * i / p.views + rng.uniform(-8, 8)
        cams[f"cam{i:02d}"] = _cam_front(p, dist=rng.uniform(2.9, 3.4),
                                         height=1.0 + 0.6 * (i % 2), yaw_deg=yaw)
    clip = _clip(out, "sequence", "gt", [person], cams, A.Lighting(), "wall", seed, p.fps,
                 moment_images=True)
    (out / "input" / "calibration.json").write_text(json.dumps(cameras_json(cams), indent=1))
    clip["inputs"].append("input/calibration.json")
    return {"description": f"{p.views} calibrated synchronised views; input/moment/*.png is "
                           "frame 0 of the sequence", "subjects": [_subject_json(sub)],
            "clips": [clip]}


def _two_people(p: Preset, seed: int, subjects: list[S.Subject]
                ) -> tuple[list[S.Subject], list[_Person], Camera]:
    """The two-people case's subjects, their walks and the camera."""
    a, b = subjects[3 % len(subjects)], subjects[4 % len(subjects)]
    pa = _person(a, Mo.walking(_rig_with_heads(a), p.frames, 1.0, 0.5, 90.0, (-0.5, 0.0, 0.0)),
                 seed)
    pb = _person(b, Mo.walking(_rig_with_heads(b), p.frames, 1.0, 0.5, -90.0,
                               (0.5, 0.9, 0.0)), seed + 1)
    cam = _cam_front(p, dist=4.2, height=1.2, target_z=0.8, fov=40.0,
                     size=(p.size[1], p.size[1]))
    return [a, b], [pa, pb], cam


def case_two_people(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                    rng: np.random.Generator) -> dict:
    subs, people, cam = _two_people(p, seed, subjects)
    clip = _clip(out, "video", "gt", people, {"cam": cam}, A.Lighting(), "image", seed,
                 p.fps)
    return {"description": "two people walking past each other; the far one is occluded "
                           "mid-clip", "subjects": [_subject_json(s) for s in subs],
            "clips": [clip]}


def two_people_alone(case_dir: Path) -> list[dict]:
    """Each person of a generated two-people case (`case_dir`, its case.json's preset and
    seed) rendered alone: same motion, camera, light and background, clips ``alone_<k>``
    with their truth under ``gt/alone_<k>``; written on first call (the bench's P2S
    against the same subject fitted alone, `worker.bench.people.run_alone`), then read
    from case.json's ``alone_clips``."""
    info = json.loads((case_dir / "case.json").read_text())
    if "alone_clips" not in info:
        p, seed = PRESETS[info["preset"]], int(info["seed"])
        _, people, cam = _two_people(p, seed, S.default_subjects(seed))
        info["alone_clips"] = [_clip(case_dir, f"alone_{k}", f"gt/alone_{k}", [person],
                                     {"cam": cam}, A.Lighting(), "image", seed, p.fps)
                               for k, person in enumerate(people)]
        (case_dir / "case.json").write_text(json.dumps(info, indent=1))
    return info["alone_clips"]


def case_part_closeups(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                       rng: np.random.Generator) -> dict:
    sub = subjects[0]
    rig = _rig_with_heads(sub)
    clips = []
    body = _person(sub, _turn(Mo.static_pose(rig, "t_pose"), p.frames), seed)
    clips.append(_clip(out, "body", "gt/body", [body], {"cam": _cam_front(p, fov=45.0)},
                       A.Lighting(), "wall", seed, p.fps))
    head = _person(sub, Mo.self_rotation(rig, p.frames, 1.0), seed)
    hz = head.frames[0].joints[rig.index["head"]]
    hcam = look_at_camera([0.0, -0.8, hz[2] + 0.05], hz + [0, 0, 0.06], *p.closeup_size,
                          fov_y_deg=30.0)
    clips.append(_clip(out, "head", "gt/head", [head], {"cam": hcam}, A.Lighting(), "wall",
                       seed + 1, p.fps))
    for side in "LR":
        hand = _person(sub, Mo.hand_motion(rig, p.frames, side), seed)
        cam = hand_closeup_camera(hand.frames[0].joints, rig, side, p.closeup_size)
        clips.append(_clip(out, f"hand_{side}", f"gt/hand_{side}", [hand], {"cam": cam},
                           A.Lighting(), "wall", seed + 2, p.fps))
    return {"description": "part videos of one subject: body (T-pose turning), head "
                           "(turning, camera on the head), each hand (moving)",
            "subjects": [_subject_json(sub)], "clips": clips}


def hand_closeup_camera(joints: np.ndarray, rig: Mo.Rig, side: str,
                        size: tuple[int, int]) -> Camera:
    """The hand clips' camera: 0.45 m in front of and 0.1 m above the hand's middle (wrist
    to middle-finger knuckle) in frame 0's joints (J, 3) metres, 30 degrees field of view,
    size (width, height) pixels."""
    c = 0.5 * (joints[rig.index[f"wrist.{side}"]] + joints[rig.index[f"finger3-1.{side}"]])
    return look_at_camera(c + [0.0, -0.45, 0.1], c, *size, fov_y_deg=30.0)


def _turn(pose: np.ndarray, frames: int) -> np.ndarray:
    out = np.repeat(pose, frames, 0)
    return np.stack([Mo.with_root(out[t:t + 1], yaw_deg=360.0 * t / frames)[0]
                     for t in range(frames)])


def case_single_images(out: Path, p: Preset, seed: int, subjects: list[S.Subject],
                       rng: np.random.Generator) -> dict:
    clips, subs = [], []
    for i in range(p.images):
        sub = subjects[(i + 1) % len(subjects)]
        rig = _rig_with_heads(sub)
        pose = Mo.static_pose(rig, Mo.STATIC_POSES[i % len(Mo.STATIC_POSES)])
        person = _person(sub, pose, seed + i)
        cam = _cam_front(p, dist=rng.uniform(2.8, 3.5), height=rng.uniform(0.9, 1.5),
                         yaw_deg=rng.uniform(-40, 40), fov=rng.uniform(36, 48))
        clips.append(_clip(out, f"image_{i:02d}", f"gt/image_{i:02d}", [person], {"cam": cam},
                           A.Lighting(), "wall" if i % 2 == 0 else "image", seed + i, 1,
                           as_images=True))
        subs.append(_subject_json(sub))
    return {"description": "single photos of different people and static poses",
            "subjects": subs, "clips": clips}


BUILDERS: dict[str, Callable[..., dict]] = {
    "self_rotation": case_self_rotation,
    "walking": case_walking,
    "multiview": case_multiview,
    "two_people": case_two_people,
    "part_closeups": case_part_closeups,
    "single_images": case_single_images,
}


def generate(out_dir: str | Path, preset: str = "small", seed: int = 0,
             cases: tuple[str, ...] = CASES) -> dict[str, float]:
    """Write the benchmark cases under out_dir; returns seconds spent per case, and prints
    each case's seconds as it is done (`doppel bench generate` shows them)."""
    p = PRESETS[preset]
    out_dir = Path(out_dir)
    subjects = S.default_subjects(seed)
    timings = {}
    for ci, name in enumerate(cases):
        t0 = time.perf_counter()
        case_dir = out_dir / name
        case_dir.mkdir(parents=True, exist_ok=True)
        rng = np.random.default_rng([seed, ci])
        info = BUILDERS[name](case_dir, p, seed, subjects, rng)
        info.update({"case": name, "preset": preset, "seed": seed,
                     "units": {"length": "metres", "image": "pixels", "time": "frames"},
                     "axes": "Z up, floor z = 0, front -Y at yaw 0, subject's left +X",
                     "mask_values": "0 background; 255 person (single person) or person "
                                    "index + 1 (several people)"})
        (case_dir / "case.json").write_text(json.dumps(info, indent=1))
        timings[name] = time.perf_counter() - t0
        print(f"{name}: {timings[name]:.2f} s", flush=True)
    return timings


def main(argv: list[str] | None = None) -> None:
    """CLI: python -m worker.bench.generate OUT [--preset small|full] [--seed N]."""
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out")
    ap.add_argument("--preset", default="small", choices=sorted(PRESETS))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    a = ap.parse_args(argv)
    generate(a.out, a.preset, a.seed, tuple(a.cases))


if __name__ == "__main__":
    main()
