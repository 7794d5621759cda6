"""What the parts stages hand each other (a body video plus head and hand close-ups)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from api_schemas.jobs import MonocularOptions, PartsOptions
from api_schemas.parts import Roles
from doppel.media import Frames
from worker.body.avatar import Avatar
from worker.context import JobContext
from worker.fitting.head import HeadFit
from worker.perception.face import FaceTrack
from worker.stages.monocular.state import MonocularState


@dataclass(frozen=True)
class PartsState:
    """A parts job's results so far; each stage returns a copy with its own added.

    options: the job's options.
    roles: which uploaded file is which part (ingest).
    body: the body video's own monocular state (ingest, then perception ... frame
        refinement, run by the monocular stages); None without a body video.
    head_frames: the head video's sampled frames (ingest); face: its FaceMesh landmarks
        (perception); body_face: the body video's own face landmarks, to check that both
        videos show one person (perception); head: the head fit (head fit).
    avatar: the fused avatar (fusion), textured (texture); a head alone gives the head.
    head_avatar: the fused avatar moved through the head video (fusion), what the face's
        texture is baked from.
    kept: (V',) int64, for a head alone the whole body's index of each vertex kept
        (fusion); None when the avatar is the whole body.
    hands: side ("left"/"right") -> what the hand stages keep of it (frames, detection,
        fit), filled by ingest, perception and hand fit.
    """

    options: PartsOptions
    roles: Roles | None = None
    body: MonocularState | None = None
    head_frames: Frames | None = None
    face: FaceTrack | None = None
    body_face: FaceTrack | None = None
    head: HeadFit | None = None
    avatar: Avatar | None = None
    head_avatar: Avatar | None = None
    kept: np.ndarray | None = None
    hands: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def video_frames(self) -> Frames | None:
        """The frames the export draws its overlay on: the body video's, else the head's."""
        if self.body is not None:
            return self.body.frames
        return self.head_frames

    @property
    def camera_records(self) -> list[dict] | None:
        return None


def body_options(options: PartsOptions) -> MonocularOptions:
    """The options the body video's monocular stages run with."""
    return MonocularOptions(max_frames=options.max_frames,
                            focal_length_px=options.focal_length_px,
                            texture_size=options.texture_size,
                            consensus_shape=options.consensus_shape,
                            frame_refinement=options.frame_refinement)


class Share:
    """`ctx` seen by a step that fills [lo, hi] of the current stage: its ``progress(f)``
    reports lo + f (hi - lo); everything else is the job's context."""

    def __init__(self, ctx: JobContext, lo: float, hi: float) -> None:
        self._ctx, self._lo, self._hi = ctx, lo, hi

    def progress(self, stage_progress: float, *, force: bool = False) -> None:
        f = max(0.0, min(1.0, stage_progress))
        self._ctx.progress(self._lo + f * (self._hi - self._lo), force=force)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ctx, name)


def share(ctx: JobContext, lo: float, hi: float) -> Callable[[float], None]:
    """A progress callback filling [lo, hi] of the current stage."""
    return Share(ctx, lo, hi).progress
