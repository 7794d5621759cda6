"""Export: the avatar as files a user downloads.

Publishes ``avatar.glb`` (rigged, textured, animated; `worker.export.gltf`), ``frames.glb``
(the refined surface of every used frame), ``body.json`` (phenotype, skeleton, per-frame
bone poses, camera), ``overlay.mp4`` (the fit over the input frames) and
``turntable.png`` (front, side and back of the textured avatar). When the Khronos
validator is installed (`worker.export.validate`) both .glb files are checked and the
counts land in ``metrics["export"]["validation"]``. Adds ``metrics["export"]``.
"""

from __future__ import annotations

import json
import time

import numpy as np

from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.body.model import ANNY_TO_GLTF
from worker.context import JobContext
from worker.export import gltf, preview, validate

PHENOTYPE_LABELS = ("gender", "age", "muscle", "weight", "height", "proportions")


def body_record(avatar: Avatar, decimals: int = 6) -> dict:
    """body.json: what the fit found, JSON-ready (units and conventions stated inside)."""

    def r(a: np.ndarray) -> list:
        return np.round(np.asarray(a, np.float64), decimals).tolist()

    return {
        "units": {"length": "metres", "angles": "rotation matrices", "time": "seconds",
                  "camera_K": "pixels", "frames": "indices"},
        "axes": "anny world: Z up, the body faces -Y at rest, its left is +X. glTF files use "
                "Y up: p_gltf = gltf_from_anny @ p_anny",
        "gltf_from_anny": ANNY_TO_GLTF.tolist(),
        "phenotype": dict(zip(PHENOTYPE_LABELS, r(avatar.phenotype), strict=True)),
        "bones": {"labels": list(avatar.bone_labels),
                  "parents": [int(p) for p in avatar.bone_parents]},
        "rest_bone_poses": {
            "doc": "(B, 4, 4) world transforms of each bone at rest (head at [:3, 3])",
            "value": r(avatar.rest_bone_poses)},
        "bone_poses": {
            "doc": "(T, B, 4, 4) world transforms of each bone in each used frame; the "
                   "skinning transform of a bone is bone_poses[t, b] @ inv(rest_bone_poses[b])"
                   "; the root's translation is bone_poses[t, 0, :3, 3]",
            "value": r(avatar.bone_poses)},
        "camera": avatar.camera.to_dict("video") | {
            "convention": "OpenCV pinhole: x_cam = R @ x_world + t (metres); x right, y down, "
                          "z forward; pixel = K @ x_cam / z, pixel centres at integers; no "
                          "distortion; size of the sampled frames"},
        "fps": float(avatar.fps),
        "frame_indices": {"doc": "each used frame's index in the source video",
                          "value": [int(i) for i in avatar.frame_indices]},
        "sample_indices": {"doc": "each used frame's index among the sampled frames",
                           "value": [int(i) for i in avatar.sample_indices]},
        "frames": avatar.num_frames,
    }


def run(ctx: JobContext) -> None:
    avatar: Avatar = ctx.data["avatar"]
    frames: Frames = ctx.data["frames"]
    wd = ctx.workdir
    walls: dict[str, float] = {}
    files: dict[str, int] = {}

    def timed(name: str, fn, media_type: str, done: float):
        t0 = time.perf_counter()
        path = fn()
        walls[name] = round(time.perf_counter() - t0, 3)
        files[name] = path.stat().st_size
        ctx.publish(name, path, media_type)
        ctx.progress(done)
        return path

    glb = timed("avatar.glb", lambda: gltf.write_avatar_glb(avatar, wd / "avatar.glb"),
                "model/gltf-binary", 0.15)
    fglb = timed("frames.glb", lambda: gltf.write_frames_glb(avatar, wd / "frames.glb"),
                 "model/gltf-binary", 0.35)

    def body_json():
        path = wd / "body.json"
        rec = body_record(avatar)
        if "camera_records" in ctx.data:  # a multi-view capture: every calibrated camera
            rec["cameras"] = ctx.data["camera_records"]
        path.write_text(json.dumps(rec, separators=(",", ":")))
        return path

    timed("body.json", body_json, "application/json", 0.4)
    codec: dict[str, str] = {}

    def overlay():
        path = wd / "overlay.mp4"
        codec["overlay"] = preview.overlay_video(
            avatar, frames.images, path, progress=lambda f: ctx.progress(0.4 + 0.45 * f))
        return path

    timed("overlay.mp4", overlay, "video/mp4", 0.85)
    timed("turntable.png", lambda: preview.write_png(wd / "turntable.png",
                                                     preview.turntable(avatar)),
          "image/png", 0.95)

    report: dict = {}
    if validate.available():
        t0 = time.perf_counter()
        for name, path in (("avatar.glb", glb), ("frames.glb", fglb)):
            try:
                report[name] = validate.summary(validate.validate(path))
            except (RuntimeError, OSError) as e:
                report[name] = {"error": str(e)[:500]}
                continue
            if report[name]["errors"]:
                ctx.warn(f"{name} has {report[name]['errors']} glTF validation errors: "
                         f"{', '.join(report[name]['codes'][:5])}")
        walls["validation"] = round(time.perf_counter() - t0, 3)
    ctx.metrics["export"] = {
        "bytes": files,
        "wall_s": walls,
        "overlay_codec": codec.get("overlay"),
        "glb_vertices": int(len(gltf.split_seams(avatar.faces, avatar.face_uv,
                                                 avatar.uv).source)),
        "joints": len(avatar.bone_labels),
        "frames": avatar.num_frames,
        "validation": report or None,
    }
