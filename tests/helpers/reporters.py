"""Reporters for running stages outside a job."""

from __future__ import annotations

from worker.context import Reporter


class Quiet(Reporter):
    """Drops progress and artifacts."""

    def progress(self, *a) -> None:
        pass

    def artifact(self, *a) -> None:
        pass
