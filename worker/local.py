"""Running a job in this process (`doppel run`): a progress bar and an output directory."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from worker.context import Reporter


class ConsoleReporter(Reporter):
    """Draws a progress bar on stderr and copies artifacts into `out`."""

    def __init__(self, out: Path) -> None:
        self.out = Path(out)

    def progress(self, stage: str, stage_progress: float, progress: float, eta_s: float | None,
                 ) -> None:
        from doppel.cli import progress_line

        print(progress_line(stage, stage_progress, progress, eta_s), end="", file=sys.stderr,
              flush=True)

    def artifact(self, name: str, path: Path, media_type: str) -> None:
        dst = self.out / name
        if Path(path).resolve() != dst.resolve():
            shutil.copyfile(path, dst)

    def warn(self, message: str) -> None:
        print(f"\nwarning: {message}", file=sys.stderr)
