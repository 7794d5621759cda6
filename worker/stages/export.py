"""Export stage, the same for every kind: the avatar as files a user downloads.

Publishes ``avatar.glb`` (rigged, textured, animated; `worker.export.gltf`), ``frames.glb``
(the refined surface of every used frame), ``body.json`` (`worker.export.body_json`; a
multi-view job's also lists every calibrated camera), ``overlay.mp4`` (the fit over the
frames of the video or of the first fit view) and ``turntable.png`` (front, side and back
of the textured avatar). When the Khronos validator is installed
(`worker.export.validate`) both .glb files are checked (in Node processes started as soon
as they are written, so the check runs beside the overlay's rendering) and the counts land
in ``metrics["export"]["validation"]``. Adds ``metrics["export"]``; the state is unchanged.

The options ``formats`` and ``skeleton`` (`api_schemas.jobs`) add files: ``avatar.fbx``
(Blender converts avatar.glb: `worker.export.blender`), ``motion.bvh``
(`worker.export.bvh`) and ``avatar.vrm`` (`worker.export.vrm`); with ``skeleton:
"mixamo"`` every rigged file (avatar.glb, .fbx, .vrm, .bvh) is on Mixamo's skeleton
(`worker.body.mixamo`), while frames.glb, body.json and the previews keep the fit's own.
A worker without Blender makes no FBX and says so in a warning.
"""

from __future__ import annotations

import json
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol, TypeVar

from api_schemas.jobs import EXPORT_FILES
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.body.mixamo import to_mixamo
from worker.context import JobContext
from worker.export import blender, bvh, gltf, preview, validate, vrm
from worker.export.body_json import body_record
from worker.stages.state import need


class Exportable(Protocol):
    """What a kind's state offers the export: its avatar, the frames to draw the overlay
    on, and its calibrated cameras (None for one video)."""

    @property
    def avatar(self) -> Avatar | None: ...

    @property
    def video_frames(self) -> Frames | None: ...

    @property
    def camera_records(self) -> list[dict] | None: ...


S = TypeVar("S", bound=Exportable)


class Publisher:
    """Writes, times and publishes a job's export files (every kind's export stage).

    files: name -> bytes; walls: name -> seconds to write it (and "validation")."""

    def __init__(self, ctx: JobContext) -> None:
        self.ctx = ctx
        self.files: dict[str, int] = {}
        self.walls: dict[str, float] = {}
        self.running: dict[str, subprocess.Popen] = {}

    def timed(self, name: str, fn: Callable[[], Path], media_type: str, done: float
              ) -> Path:
        """Write the file with `fn`, publish it as `name`, then report `done` (0..1)."""
        t0 = time.perf_counter()
        path = fn()
        self.walls[name] = round(time.perf_counter() - t0, 3)
        self.files[name] = path.stat().st_size
        self.ctx.publish(name, path, media_type)
        self.ctx.progress(done)
        return path

    def start_validation(self, glbs: dict[str, Path]) -> None:
        """Start the validator on each .glb now (one Node process each), so that it runs on
        the other core while the stage writes the rest; `validate` collects them."""
        if not validate.available():
            return
        for name, path in glbs.items():
            try:
                self.running[name] = validate.start(path)
            except OSError:
                pass  # `validate` runs it again and reports the error

    def validate(self, glbs: dict[str, Path]) -> dict | None:
        """The Khronos validator's summary of each .glb (None when it is not installed);
        a file with errors is also a warning of the job. Those `start_validation` began
        are collected, the others run now ("validation" wall: the time waited here)."""
        if not validate.available():
            return None
        report: dict = {}
        t0 = time.perf_counter()
        for name, path in glbs.items():
            try:
                proc = self.running.pop(name, None)
                report[name] = validate.summary(validate.finish(proc, path) if proc
                                                else validate.validate(path))
            except (RuntimeError, OSError) as e:
                report[name] = {"error": str(e)[:500]}
                continue
            if report[name]["errors"]:
                self.ctx.warn(f"{name} has {report[name]['errors']} glTF validation errors: "
                              f"{', '.join(report[name]['codes'][:5])}")
        self.walls["validation"] = round(time.perf_counter() - t0, 3)
        return report or None


def run(ctx: JobContext, state: S) -> S:
    avatar = need(state.avatar, "avatar")
    frames = need(state.video_frames, "frames")
    wd = ctx.workdir
    out = Publisher(ctx)
    timed = out.timed

    formats = list(getattr(state.options, "formats", ["glb"]))
    skeleton = getattr(state.options, "skeleton", "anny")
    rigged = rig(out, avatar, skeleton)
    # photos around a person are no sequence: the avatar gets no animation, its rest pose
    glb = timed("avatar.glb", lambda: gltf.write_avatar_glb(rigged, wd / "avatar.glb",
                                                            animate=not frames.stills),
                "model/gltf-binary", 0.15)
    fglb = timed("frames.glb", lambda: gltf.write_frames_glb(avatar, wd / "frames.glb"),
                 "model/gltf-binary", 0.35)

    def body_json() -> Path:
        path = wd / "body.json"
        rec = body_record(avatar)
        if state.camera_records is not None:  # a multi-view capture: every camera
            rec["cameras"] = state.camera_records
        path.write_text(json.dumps(rec, separators=(",", ":")))
        return path

    out.start_validation({"avatar.glb": glb, "frames.glb": fglb})
    timed("body.json", body_json, "application/json", 0.4)
    codec: dict[str, str] = {}

    def overlay() -> Path:
        path = wd / "overlay.mp4"
        codec["overlay"] = preview.overlay_video(
            avatar, frames.images, path, progress=lambda f: ctx.progress(0.4 + 0.45 * f))
        return path

    timed("overlay.mp4", overlay, "video/mp4", 0.85)
    timed("turntable.png", lambda: preview.write_png(wd / "turntable.png",
                                                     preview.turntable(avatar)),
          "image/png", 0.95)

    checked = {"avatar.glb": glb, "frames.glb": fglb}
    checked |= extra_formats(ctx, out, rigged, glb, formats)
    report = out.validate(checked)
    ctx.metrics["export"] = {
        "bytes": out.files,
        "wall_s": out.walls,
        "overlay_codec": codec.get("overlay"),
        "glb_vertices": int(len(gltf.split_seams(avatar.faces, avatar.face_uv,
                                                 avatar.uv).source)),
        "joints": len(rigged.bone_labels),
        "formats": [f for f in formats if EXPORT_FILES[f] in out.files],
        "skeleton": skeleton,
        "frames": avatar.num_frames,
        "validation": report,
    }
    return state


def rig(out: Publisher, avatar: Avatar, skeleton: str) -> Avatar:
    """The avatar on the skeleton asked for (``"mixamo"``: re-rigged, its wall time added
    to ``out.walls["mixamo"]``; ``"anny"``: as it is)."""
    if skeleton != "mixamo":
        return avatar
    t0 = time.perf_counter()
    rigged = to_mixamo(avatar)
    out.walls["mixamo"] = round(out.walls.get("mixamo", 0.0) + time.perf_counter() - t0, 3)
    return rigged


def extra_formats(ctx: JobContext, out: Publisher, avatar: Avatar, glb: Path,
                  formats: list[str], names: dict[str, str] | None = None,
                  done: float = 0.98) -> dict[str, Path]:
    """Write and publish the formats asked for besides the .glb (already written at `glb`
    from the same `avatar`), each under names[format] (default `EXPORT_FILES`: avatar.fbx,
    motion.bvh, avatar.vrm), reporting the stage `done` (0..1) after each; returns the
    glTF-based ones to validate."""
    names = EXPORT_FILES if names is None else names
    wd = ctx.workdir
    checked: dict[str, Path] = {}
    if "fbx" in formats:
        s = ctx.settings
        name = names["fbx"]
        if blender.available(s.blender):
            out.timed(name, lambda: blender.glb_to_fbx(
                glb, wd / name, avatar.fps, s.blender, s.blender_timeout_s),
                "application/octet-stream", done)
        else:
            ctx.warn(f"{name} was not made: Blender is not installed on this worker "
                     "(apt-get install blender python3-numpy)")
    if "bvh" in formats:
        out.timed(names["bvh"], lambda: bvh.write_bvh(avatar, wd / names["bvh"]),
                  "text/plain", done)
    if "vrm" in formats:
        checked[names["vrm"]] = out.timed(
            names["vrm"], lambda: vrm.write_vrm(avatar, wd / names["vrm"]),
            "model/gltf-binary", done)
    return checked
