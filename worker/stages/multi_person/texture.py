"""Texture stage: each person's UV texture baked from the pixels where they are the one
seen (`worker.texture.bake` with the instance masks), so nobody's texture holds whoever
walked in front of them.

Returns the state with each avatar's ``texture``; publishes ``texture_<k>.png`` and adds
``metrics["texture"]``.
"""

from __future__ import annotations

from dataclasses import replace

from worker.context import JobContext
from worker.export.preview import write_png
from worker.stages.monocular.texture import LOW_COVERAGE, MAX_VIEWS
from worker.stages.multi_person.state import MultiPersonState
from worker.stages.state import need
from worker.texture.bake import bake_texture


def run(ctx: JobContext, state: MultiPersonState) -> MultiPersonState:
    avatars = need(state.avatars, "fitted bodies")
    frames = need(state.frames, "frames")
    people = need(state.people, "people")
    inst = need(state.instances, "instance masks")
    size = state.options.texture_size
    P = len(avatars)
    out, per_person = [], []
    for k, av in enumerate(avatars):
        bake = bake_texture(av, frames.images, inst.visible[k], size=size,
                            max_views=MAX_VIEWS, found=people.persons[k].found,
                            progress=lambda f, k=k: ctx.progress(0.95 * (k + f) / P))
        out.append(replace(av, texture=bake.texture))
        path = write_png(ctx.workdir / f"texture_{k}.png", bake.texture)
        ctx.publish(path.name, path, "image/png")
        per_person.append({"texels_seen_share": round(bake.seen_share, 4),
                           "views_used": int(len(bake.views)),
                           "bake_wall_s": round(bake.wall_s, 3)})
        if bake.seen_share < LOW_COVERAGE:
            ctx.warn(f"only {100 * bake.seen_share:.0f}% of person {k}'s texture was seen; "
                     "the rest is filled in from neighbouring colours")
    ctx.metrics["texture"] = {"size": size, "per_person": per_person}
    return replace(state, avatars=tuple(out))
