"""What a stage sees of its job besides its kind's state: inputs, settings, a place to
work, and ways to report.

The same stages run under the RQ worker (reporting to the job's Redis record and writing
artifacts to the object store), under `doppel run` (a progress bar and a directory) and
in the benchmark: the difference is the `Reporter`. What the stages hand each other is
not here but in their kind's typed state (`worker.stages.<kind>.state`).
"""

from __future__ import annotations

import abc
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from api_schemas.jobs import JobOptions
from doppel.settings import Settings
from worker.eta import EtaEstimator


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
    """One job while its stages run.

    options: the job's options (its kind's model from `api_schemas.jobs`).
    inputs: the uploaded files as local paths, in upload order.
    workdir: a private directory for intermediate files, removed when the job ends.
    metrics: what ends in ``metrics.json``; stages add their own sections.
    plan: (stage name, weight) of every stage this job runs, in order, set by
        `worker.pipeline` before the first stage; a weight is the stage's rough share of
        the job's time, for the whole-job progress and ETA.
    """

    job_id: str
    options: JobOptions
    inputs: list[Path]
    workdir: Path
    settings: Settings
    reporter: Reporter
    metrics: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    plan: list[tuple[str, float]] = field(default_factory=list)
    _stage_index: int = 0
    _t0: float = field(default_factory=time.monotonic)
    _last_report: float = 0.0
    _eta: EtaEstimator | None = None

    @property
    def device(self) -> str:
        """"cuda" when asked for or when "auto" finds CUDA, else "cpu"."""
        if self.settings.device != "auto":
            return self.settings.device
        import torch

        return "cuda" if torch.cuda.is_available() else "cpu"

    @property
    def stage(self) -> str:
        """The name of the stage running now ("" before the first)."""
        return self.plan[self._stage_index][0] if self.plan else ""

    def begin_stage(self, index: int) -> None:
        """Stage `index` of the plan starts."""
        self._stage_index = index
        if self._eta is None:
            self._eta = EtaEstimator([w for _, w in self.plan], self._t0)
        self._eta.begin(index, time.monotonic())
        self.progress(0.0, force=True)

    def job_progress(self, stage_progress: float) -> float:
        """The whole job's progress (0..1) when the current stage is `stage_progress` done."""
        total = sum(w for _, w in self.plan) or 1.0
        done = sum(w for _, w in self.plan[: self._stage_index])
        cur = self.plan[self._stage_index][1] if self.plan else 0.0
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
        eta = self._eta.eta(stage_progress, now) if self._eta is not None else None
        self.reporter.progress(self.stage, stage_progress, p, eta)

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
