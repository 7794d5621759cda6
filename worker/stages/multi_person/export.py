"""Export stage for several people: each person as files a user downloads, and everyone
together.

Publishes ``person_<k>.glb`` per person (rigged, textured, animated, as the monocular
``avatar.glb``; `worker.export.gltf`), ``scene.glb`` (everybody, animated, in the one
world, with the video's camera), ``people.json`` (each person's `body_record`) and
``overlay.mp4`` (every fit over the frames, each person in their colour). When the
Khronos validator is installed every .glb and .vrm is checked. The options ``formats``
and ``skeleton`` add each person's ``person_<k>.fbx``, ``person_<k>.bvh`` and
``person_<k>.vrm`` and choose the skeleton of the person files, as the one-person export
(`worker.stages.export.extra_formats`); scene.glb keeps anny's. Adds
``metrics["export"]``; the state is unchanged.
"""

from __future__ import annotations

import json
from pathlib import Path

from api_schemas.jobs import person_files
from worker.context import JobContext
from worker.export import gltf, preview
from worker.export.body_json import body_record
from worker.stages.export import Publisher, extra_formats, rig
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    avatars = list(need(state.avatars, "avatars"))
    frames = need(state.video_frames, "frames")
    wd = ctx.workdir
    out = Publisher(ctx)
    timed = out.timed
    glbs: dict[str, Path] = {}

    formats = list(state.options.formats)
    for k, av in enumerate(avatars):
        name = f"person_{k}.glb"
        rigged = rig(out, av, state.options.skeleton)
        done = 0.3 * (k + 1) / len(avatars)
        glbs[name] = timed(name, lambda r=rigged, name=name: gltf.write_avatar_glb(r, wd / name),
                           "model/gltf-binary", done)
        glbs |= extra_formats(ctx, out, rigged, glbs[name], formats, person_files(k), done)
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
    report = out.validate(glbs)
    ctx.metrics["export"] = {
        "people": len(avatars),
        "formats": formats,
        "skeleton": state.options.skeleton,
        "bytes": out.files,
        "wall_s": out.walls,
        "overlay_codec": codec.get("overlay"),
        "validation": report,
    }
    return state
