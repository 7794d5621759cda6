"""`doppel bench speed`: how long a monocular job takes, stage by stage, on real clips.

The issue's speed goal is the whole job in less wall time than the video lasts, on the
53-frame self-rotation clip and on a 10 s 720p clip. Footage of that length with a person
in every frame is not among the real clips, so `looped_clip` makes one from the real
self-rotation GIF: its frames scaled into a 1280x720 picture (grey bars at the sides)
and played over and over for 10 s at the GIF's rate: the person turns about six times.

Each clip runs the full pipeline in this process with the job defaults (plus `options`),
and one table prints wall seconds per stage, the total, the video's length, their ratio
and peak memory, a second the same in CPU seconds (what the shared box's load changes
least), a third what the run measured without ground truth.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from api_schemas.jobs import MonocularOptions
from doppel import media
from doppel.footage import SELF_ROTATION, find_real
from doppel.settings import Settings
from worker.bench.suite import find_real_clips, real_table, run_real_clips, timing_table

LOOPED_SIZE = (1280, 720)  # width, height in pixels
LOOPED_SECONDS = 10.0


def looped_clip(src: Path, out: Path, size: tuple[int, int] = LOOPED_SIZE,
                seconds: float = LOOPED_SECONDS) -> Path:
    """Write `out` (MP4, mp4v): the frames of `src` letterboxed into `size` (w, h) pixels
    and repeated for `seconds` at the source's frame rate. Returns `out`."""
    frames = media.read_frames(src, media.sniff(src), max_frames=100_000, max_side=100_000)
    w, h = size
    fps = frames.source_fps
    n = round(seconds * fps)
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    try:
        for i in range(n):
            img = frames.images[i % len(frames.images)]
            s = min(w / img.shape[1], h / img.shape[0])
            small = cv2.resize(img, (round(img.shape[1] * s), round(img.shape[0] * s)),
                               interpolation=cv2.INTER_LINEAR)
            canvas = np.full((h, w, 3), 127, np.uint8)
            y0, x0 = (h - small.shape[0]) // 2, (w - small.shape[1]) // 2
            canvas[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
            writer.write(cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    return out


def default_clips(out: Path) -> dict[str, Path | None]:
    """The benchmark's real clips (`runner.REAL_CLIPS`; None where not found beside the
    checkout) and the looped 10 s 720p clip made from the self-rotation one (written
    under `out`)."""
    clips = find_real_clips()
    rot = find_real(SELF_ROTATION)
    if rot is not None:
        out.mkdir(parents=True, exist_ok=True)
        looped = out / "self_rotation_looped_720p_10s.mp4"
        if not looped.is_file():
            looped_clip(rot, looped)
        clips["self_rotation_looped_720p_10s"] = looped
    return clips


def cpu_rows(timings: list[tuple[str, dict[str, Any]]]) -> list[tuple[str, dict[str, Any]]]:
    """`timing_table` rows of CPU seconds: each run's per-stage CPU time (``stages_cpu_s``)
    in place of its wall time, the total their sum."""
    out = []
    for label, r in timings:
        cpu = {k: v for k, v in r.get("stages_cpu_s", {}).items() if v is not None}
        out.append((label, r | {"stages_s": cpu, "runtime_s": sum(cpu.values()) or None}))
    return out


def run_speed(clips: dict[str, Path | None], out: Path, settings: Settings,
              options: dict[str, Any] | None = None) -> int:
    """Run each clip through the monocular pipeline; print the timing and real tables and
    write them to `out`/speed.md. Returns 0, 1 if a run failed, 2 if there is no clip."""
    if not any(clips.values()):
        print("doppel: no clip to time (no footage found; give files)", file=sys.stderr)
        return 2
    from worker.runner import set_torch_threads

    MonocularOptions(**(options or {}))  # bad options fail here, before any clip runs
    set_torch_threads(settings)
    out.mkdir(parents=True, exist_ok=True)
    rows, timings, failed = run_real_clips(clips, out, settings, options)
    text = (f"Wall seconds:\n\n{timing_table(timings)}\n\nCPU seconds (this process and "
            f"its worker processes; on a shared machine the steadier measure):\n\n"
            f"{timing_table(cpu_rows(timings))}\n\n{real_table(rows)}\n")
    (out / "speed.md").write_text(text)
    print(text)
    return 1 if failed else 0
