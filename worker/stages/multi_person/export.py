"""Export stage for several people: each person as files a user downloads, and everyone
together.

Publishes ``person_<k>.glb`` per person (rigged, textured, animated, as the monocular
``avatar.glb``; `worker.export.gltf`), ``scene.glb`` (everybody, animated, in the one
world, with the video's camera), ``people.json`` (each person's `body_record`) and
``overlay.mp4`` (every fit over the frames, each person in their colour). When the
Khronos validator is installed every .glb is checked. Adds ``metrics["export"]``; the
state is unchanged.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from worker.context import JobContext
from worker.export import gltf, preview, validate
from worker.export.body_json import body_record
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    avatars = list(need(state.avatars, "avatars"))
    frames = need(state.video_frames, "frames")
    wd = ctx.workdir
    walls: dict[str, float] = {}
    files: dict[str, int] = {}
    glbs: dict[str, Path] = {}

    def timed(name: str, fn: Callable[[], Path], media_type: str, done: float) -> Path:
        t0 = time.perf_counter()
        path = fn()
        walls[name] = round(time.perf_counter() - t0, 3)
        files[name] = path.stat().st_size
        ctx.publish(name, path, media_type)
        ctx.progress(done)
        return path

    for k, av in enumerate(avatars):
        name = f"person_{k}.glb"
        glbs[name] = timed(name, lambda av=av, name=name: gltf.write_avatar_glb(av, wd / name),
                           "model/gltf-binary", 0.3 * (k + 1) / len(avatars))
    glbs["scene.glb"] = timed("scene.glb",
                              lambda: gltf.write_scene_glb(avatars, wd / "scene.glb"),
                              "model/gltf-binary", 0.4)

    def people_json() -> Path:
        path = wd / "people.json"
        path.write_text(json.dumps({"people": [body_record(av) for av in avatars]},
                                   separators=(",", ":")))
        return path

    timed("people.json", people_json, "application/json", 0.45)
    codec: dict[str, str] = {}

    def overlay() -> Path:
        path = wd / "overlay.mp4"
        shots = preview.people_overlay_frames(
            avatars, frames.images, progress=lambda f: ctx.progress(0.45 + 0.45 * f))
        codec["overlay"] = preview.write_video(path, shots, avatars[0].fps)
        return path

    timed("overlay.mp4", overlay, "video/mp4", 0.9)
    report: dict = {}
    if validate.available():
        t0 = time.perf_counter()
        for name, path in glbs.items():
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
        "people": len(avatars),
        "bytes": files,
        "wall_s": walls,
        "overlay_codec": codec.get("overlay"),
        "validation": report or None,
    }
    return state
