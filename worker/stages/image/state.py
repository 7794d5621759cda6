"""What the image stages hand each other (one photo of one person)."""

from __future__ import annotations

from dataclasses import dataclass

from api_schemas.jobs import ImageOptions
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.perception.pose import Perception
from worker.stages.state import OneCamera


@dataclass(frozen=True)
class ImageState(OneCamera):
    """An image job's results so far; each stage returns a copy with its own added.

    options: the job's options.
    frames: the photo as a one-frame `Frames` (ingest).
    perception: the person's landmarks and mask in the photo (perception).
    avatar: the fitted body, one frame (body fit); with the clothed offsets from the
        photo's silhouette (clothed shape) and the texture (texture).
    """

    options: ImageOptions
    frames: Frames | None = None
    perception: Perception | None = None
    avatar: Avatar | None = None
