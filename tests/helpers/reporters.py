"""Reporters for running stages outside a job."""

from __future__ import annotations

from pathlib import Path

from worker.context import Reporter


class Quiet(Reporter):
    """Drops progress and artifacts."""

    def progress(self, *a) -> None:
        pass

    def artifact(self, *a) -> None:
        pass


class Recorder(Reporter):
    """Keeps the published artifacts (name -> (path, media type)), the warnings and the
    last stage progress."""

    def __init__(self) -> None:
        self.artifacts: dict[str, tuple[Path, str]] = {}
        self.warnings: list[str] = []
        self.last = 0.0

    def progress(self, stage, stage_progress, progress, eta_s):
        self.last = stage_progress

    def artifact(self, name, path, media_type):
        self.artifacts[name] = (Path(path), media_type)

    def warn(self, message):
        self.warnings.append(message)
