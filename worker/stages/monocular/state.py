"""What the monocular stages hand each other (one video of one person)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from api_schemas.jobs import MonocularOptions
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.perception.pose import Perception
from worker.stages.state import OneCamera


@dataclass(frozen=True)
class MonocularState(OneCamera):
    """A monocular job's results so far; each stage returns a copy with its own added.

    options: the job's options.
    frames: the sampled frames (ingest).
    perception: landmarks and masks per sampled frame, one person (perception).
    avatar: the fitted body (body fit); with the clothed offsets D (consensus shape), the
        per-frame offsets (frame refinement) and the texture (texture).
    frame_ious: (T,) float, each avatar frame's silhouette IoU of the clothed, unrefined
        mesh (consensus shape), so that the refinement need not render them again.
    """

    options: MonocularOptions
    frames: Frames | None = None
    perception: Perception | None = None
    avatar: Avatar | None = None
    frame_ious: np.ndarray | None = None
