"""What the `doppel` command shows on a terminal: the progress line, and the reporter
that runs a job in this process (`doppel run`) with that line and an output directory."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from worker.context import Reporter


def progress_line(stage: str, stage_p: float, p: float, eta: float | None) -> str:
    """One carriage-returned line: a bar for the whole job, the stage and its share done,
    the ETA in seconds (blank while unknown). stage_p, p: 0..1."""
    width = 30
    bar = "#" * round(p * width) + "-" * (width - round(p * width))
    eta_s = f" eta {eta:4.0f}s" if eta is not None else ""
    return f"\r[{bar}] {p * 100:5.1f}%  {stage:<14} {stage_p * 100:5.1f}%{eta_s}   "


class ConsoleReporter(Reporter):
    """Draws a progress bar on stderr and copies artifacts into `out`."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)

    def progress(self, stage: str, stage_progress: float, progress: float, eta_s: float | None,
                 ) -> None:
        print(progress_line(stage, stage_progress, progress, eta_s), end="", file=sys.stderr,
              flush=True)

    def artifact(self, name: str, path: Path, media_type: str) -> None:
        dst = self.out / name
        if Path(path).resolve() != dst.resolve():
            shutil.copyfile(path, dst)

    def warn(self, message: str) -> None:
        print(f"\nwarning: {message}", file=sys.stderr)
