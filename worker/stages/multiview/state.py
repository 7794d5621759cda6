"""What the multi-view stages hand each other (synchronised, calibrated views).
Shapes: C views (held-out ones included), N sampled frames a view, T fitted frames."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from api_schemas.jobs import MultiviewOptions
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.clothing.shape_matching import Deformed
from worker.multiview.calibration import CalibratedView
from worker.perception.pose import Perception
from worker.render.camera import Camera


@dataclass(frozen=True)
class Views:
    """The ingested views, in upload order.

    names: C view names (file or folder stems, as the user named them).
    frames: C sampled frames, undistorted and padded to one size (N each).
    sources: C (path, media type) of each view's upload, to decode again (`decode_at`).
    calibration: C calibrated cameras as read, in view order.
    cameras: C pinhole cameras of the prepared frames.
    fit: (C,) bool, the views the fit uses (False: held out and scored).
    records: C camera records for ``body.json``.
    """

    names: list[str]
    frames: list[Frames]
    sources: list[tuple[Path, str]]
    calibration: list[CalibratedView]
    cameras: list[Camera]
    fit: np.ndarray
    records: list[dict]

    @property
    def first_fit(self) -> int:
        """The index of the first fit view (the avatar's camera, the overlay's video)."""
        return int(np.flatnonzero(self.fit)[0])


@dataclass(frozen=True)
class Detections:
    """Per-view perception of the fitted frames.

    per_view: C `Perception` over each view's N sampled frames.
    fitted: (T,) int64 sample indices of the frames two or more fit views see.
    images: (C, T, H, W, 3) uint8 RGB of the fitted frames.
    masks: (C, T, H, W) bool person masks of the fitted frames (cleared where a view's
        detection is of somebody else, `worker.multiview.skeleton.other_person`).
    """

    per_view: list[Perception]
    fitted: np.ndarray
    images: np.ndarray
    masks: np.ndarray


@dataclass(frozen=True)
class Skeleton:
    """The triangulated person. points: (T, 23, 3) metres, NaN where no two views agree;
    keypoints: (C, T, 23, 2) px anny-ordered detections per view; confidence: (C, T, 23),
    0 for detections of somebody else."""

    points: np.ndarray
    keypoints: np.ndarray
    confidence: np.ndarray


@dataclass(frozen=True)
class MultiviewState:
    """A multi-view job's results so far; each stage returns a copy with its own added.

    views (ingest; synchronization re-decodes them), detections (perception; triangulation
    clears the masks of other people), skeleton (triangulation), avatar (body fit;
    deformation adds D and per-frame offsets, texture its texture), deformation (what the
    deformation found, kept for inspection and the benchmark), window_detections (the
    synchronization's detections of each view's sampled frames, when its window held them
    all: the perception stage uses them instead of detecting again; None per view
    otherwise).
    """

    options: MultiviewOptions
    views: Views | None = None
    detections: Detections | None = None
    skeleton: Skeleton | None = None
    avatar: Avatar | None = None
    deformation: Deformed | None = None
    window_detections: list[Perception | None] | None = None

    @property
    def video_frames(self) -> Frames | None:
        """The first fit view's frames: the one video the exports draw on."""
        return None if self.views is None else self.views.frames[self.views.first_fit]

    @property
    def camera_records(self) -> list[dict] | None:
        """Every calibrated camera, for ``body.json``."""
        return None if self.views is None else self.views.records
