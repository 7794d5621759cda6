"""What the multi_person stages hand each other (one video of several people)."""

from __future__ import annotations

from dataclasses import dataclass

from api_schemas.jobs import MultiPersonOptions
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.perception.instances import Instances
from worker.perception.people import People
from worker.stages.state import OneCamera


@dataclass(frozen=True)
class MultiPersonState(OneCamera):
    """A multi_person job's results so far; each stage returns a copy with its own added.

    options: the job's options.
    frames: the sampled frames (ingest).
    people: everyone tracked, one `Perception` each, most prominent first (perception).
    avatars: one fitted body per person, in one camera and on one floor (body fit); with
        the clothed offsets D (consensus shape) and textures (texture).
    instances: the occlusion-aware masks of every person (instance masks).
    """

    options: MultiPersonOptions
    frames: Frames | None = None
    people: People | None = None
    avatars: tuple[Avatar, ...] | None = None
    instances: Instances | None = None

