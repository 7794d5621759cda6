"""What a stage sees of its job: inputs, options, a place to work, and ways to report.

The same stages run under the RQ worker (reporting to the job's Redis record and writing
artifacts to the object store) and under `doppel run` (a progress bar and a directory):
the difference is the `Reporter`.
"""

from __future__ import annotations

import abc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from api_schemas.errors import ErrorCode, ErrorInfo
from doppel.settings import Settings


class JobCancelled(Exception):
    """Raised inside a stage when the job was cancelled; unwinds the pipeline."""


class Reporter(abc.ABC):
    """Where a running job's progress and results go."""

    @abc.abstractmethod
    def progress(self, stage: str, stage_progress: float, progress: float, eta_s: float | None,
                 ) -> None:
        """stage_progress, progress: 0..1; eta_s: seconds left for the whole job or None."""

    @abc.abstractmethod
    def artifact(self, name: str, path: Path, media_type: str) -> None:
        """Publish the local file `path` as the job's artifact `name`."""

    def work_file(self, name: str, path: Path, media_type: str) -> None:
        """Keep the intermediate file `path` with the job (not an artifact)."""

    def cancelled(self) -> bool:
        return False

    def warn(self, message: str) -> None:
        """A warning worth showing the user while the job runs."""

    def stage_done(self, stage: str, wall_s: float) -> None:
        """A stage finished after `wall_s` seconds."""


@dataclass
class JobContext:
    """The state of one job while its stages run.

    inputs: the uploaded files as local paths, in upload order.
    workdir: a private directory for intermediate files, removed when the job ends.
    data: what stages hand to later stages (frames, keypoints, fits).
    metrics: what ends in ``metrics.json``; stages add their own sections.
    """

    job_id: str
    options: BaseModel
    inputs: list[Path]
    workdir: Path
    settings: Settings
    reporter: Reporter
    data: dict[str, Any] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    # set by the pipeline runner
    _stage: str = ""
    _stage_weights: list[tuple[str, float]] = field(default_factory=list)
    _stage_index: int = 0
    _t0: float = field(default_factory=time.monotonic)
    _last_report: float = 0.0

    @property
    def device(self) -> str:
        """"cuda" when asked for or when "auto" finds CUDA, else "cpu"."""
        if self.settings.device != "auto":
            return self.settings.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"

    def begin_stage(self, index: int) -> None:
        self._stage_index = index
        self._stage = self._stage_weights[index][0]
        self.progress(0.0, force=True)

    def job_progress(self, stage_progress: float) -> float:
        total = sum(w for _, w in self._stage_weights) or 1.0
        done = sum(w for _, w in self._stage_weights[: self._stage_index])
        cur = self._stage_weights[self._stage_index][1] if self._stage_weights else 0.0
        return min(1.0, (done + cur * stage_progress) / total)

    def progress(self, stage_progress: float, *, force: bool = False) -> None:
        """Report how far the current stage is (0..1). Cheap to call often: reports are
        throttled to 5 a second. Raises `JobCancelled` once the job was cancelled."""
        now = time.monotonic()
        if not force and now - self._last_report < 0.2:
            return
        self._last_report = now
        if self.reporter.cancelled():
            raise JobCancelled(self.job_id)
        stage_progress = max(0.0, min(1.0, stage_progress))
        p = self.job_progress(stage_progress)
        elapsed = now - self._t0
        eta = elapsed / p * (1.0 - p) if p > 0.03 else None
        self.reporter.progress(self._stage, stage_progress, p, eta)

    def warn(self, message: str) -> None:
        if message not in self.warnings:
            self.warnings.append(message)
            self.reporter.warn(message)

    def publish(self, name: str, path: Path, media_type: str) -> None:
        """Make the local file an artifact of the job."""
        self.reporter.artifact(name, Path(path), media_type)

    def save_work(self, name: str, path: Path, media_type: str) -> None:
        """Keep an intermediate file with the job (the store's ``work/``)."""
        self.reporter.work_file(name, Path(path), media_type)

    def publish_json(self, name: str, obj: Any) -> Path:
        path = self.workdir / name
        path.write_text(json.dumps(obj, indent=1, default=_json_default))
        self.publish(name, path, "application/json")
        return path


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o)}")


def error_dict(code: ErrorCode, message: str, hint: str = "") -> dict:
    return ErrorInfo(code=code, message=message, hint=hint).model_dump(mode="json",
                                                                       exclude_none=True)
