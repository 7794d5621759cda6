"""Jobs as the API shows them: kinds, states, per-kind options, status and artifacts."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationInfo,
    field_validator,
)

from api_schemas.errors import ErrorInfo
from api_schemas.kinds import STAGES, JobKind, stages_that_run

__all__ = ["JobKind"]  # re-exported: a job's kind is part of what the API shows


class JobState(StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"


TERMINAL_STATES = frozenset({JobState.succeeded, JobState.failed, JobState.cancelled})
IN_FLIGHT_STATES = frozenset({JobState.queued, JobState.running})


class _Options(BaseModel):
    model_config = ConfigDict(extra="forbid")

    @field_validator("until", check_fields=False)
    @classmethod
    def _until_runs(cls, until: str | None, info: ValidationInfo) -> str | None:
        """``until`` names a stage this job runs: one of its kind's stages, and not one
        that its own options switch off. The only check of ``until``: the API and the
        worker both rely on it (fields are validated in order, so the switches, declared
        before ``until``, are in ``info.data``)."""
        if not until:
            return None
        kind = cls.model_fields["kind"].default
        names = stages_that_run(kind, info.data)
        if until not in names:
            off = [s.name for s in STAGES.get(JobKind(kind), ()) if s.name == until]
            why = "is switched off by these options" if off else "is not a stage of this kind"
            raise ValueError(f"{until!r} {why}; the stages of this {kind} job: "
                             f"{', '.join(names)}")
        return until


class MonocularOptions(_Options):
    """One video of one person: a self-rotation turn or a person moving."""

    kind: Literal["monocular"] = "monocular"
    max_frames: int = Field(120, ge=4, le=1000, description="Frames sampled from the video.")
    focal_length_px: float | None = Field(
        None, gt=0, description="Camera focal length in pixels, if known."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Baked texture side, px.")
    consensus_shape: bool = Field(True, description="Grow the clothed shape D (else the naked "
                                  "fitted body is the result).")
    frame_refinement: bool = Field(True, description="Refine each frame's surface on top of D.")
    until: str | None = Field(None, description='Stop after this stage (e.g. "perception" for '
                              "landmarks and masks only); all stages when empty.")


class MultiviewOptions(_Options):
    """Synchronized views from calibrated cameras."""

    kind: Literal["multiview"] = "multiview"
    calibration: str | None = Field(None, description="File name of the calibration (when "
                                    "the upload holds several text files).")
    max_frames: int = Field(30, ge=1, le=1000, description="Frames sampled from each view.")
    held_out_view: int | None = Field(None, ge=0, description="Index (in upload order) of a "
                                      "view the fit does not use, scored instead.")
    texture_size: Literal[256, 512, 1024, 2048] = Field(1024, description="Baked texture "
                                                        "side, px.")
    deformation: bool = Field(True, description="Deform the body to the views' silhouettes "
                              "(else the fitted naked body is the result).")
    synchronize: bool = Field(False, description="Search each view's frame offset (up to "
                              "0.2 s) against the first fit view and remove it; detects every "
                              "frame of up to 120, so it costs time (else the views are taken "
                              "as synchronised).")
    until: str | None = Field(None, description='Stop after this stage (e.g. "triangulation"); '
                              "all stages when empty.")


class PartsOptions(_Options):
    """A body video plus close-ups of the head and hands, fused into one avatar."""

    kind: Literal["parts"] = "parts"
    body: str | None = Field(None, description="File name of the body video.")
    head: str | None = Field(None, description="File name of the head video.")
    hands: list[str] = Field(default_factory=list, description="File names of hand videos.")
    max_frames: int = Field(120, ge=4, le=1000, description="Frames sampled from the body "
                            "video.")
    head_max_frames: int = Field(60, ge=2, le=1000, description="Frames sampled from the "
                                 "head video (every other one shapes the head, the rest are "
                                 "held out and scored).")
    hand_max_frames: int = Field(30, ge=1, le=1000, description="Frames sampled from each "
                                 "hand video.")
    focal_length_px: float | None = Field(
        None, gt=0, description="Body camera focal length in pixels, if known."
    )
    head_focal_length_px: float | None = Field(
        None, gt=0, description="Head camera focal length in pixels, if known."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Baked texture side, px.")
    consensus_shape: bool = Field(True, description="Grow the body's clothed shape D (else "
                                  "the naked fitted body is the base).")
    frame_refinement: bool = Field(True, description="Refine each body frame's surface on "
                                   "top of D.")
    until: str | None = Field(None, description='Stop after this stage (e.g. "head fit"); '
                              "all stages when empty.")


class MultiPersonOptions(_Options):
    """One video with several people."""

    kind: Literal["multi_person"] = "multi_person"
    max_people: int = Field(4, ge=1, le=16, description="People reconstructed at most; the "
                            "most prominent are kept and the others named in a warning.")
    max_frames: int = Field(120, ge=4, le=1000, description="Frames sampled from the video.")
    focal_length_px: float | None = Field(
        None, gt=0, description="Camera focal length in pixels, if known."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Baked texture side "
                                                   "per person, px.")
    consensus_shape: bool = Field(True, description="Grow each person's clothed shape D "
                                  "(else the naked fitted bodies are the result).")
    until: str | None = Field(None, description='Stop after this stage (e.g. "perception" for '
                              "everyone's landmarks and masks only); all stages when empty.")


class ImageOptions(_Options):
    """One photo of a person."""

    kind: Literal["image"] = "image"
    focal_length_px: float | None = Field(
        None, gt=0, description="Camera focal length in pixels, if known."
    )
    texture_size: Literal[256, 512, 1024, 2048] = Field(1024, description="Baked texture "
                                                        "side, px.")
    method: Literal["classical", "implicit"] = Field(
        "classical", description='How the clothed surface is made: "classical" grows '
        "offsets on the fitted body to the photo's silhouette; \"implicit\" is the learned "
        "occupancy network (seed 001).")
    resolution: Literal[64, 96, 128, 256] = Field(96, description="Marching-cubes grid "
                                                  "(implicit method), cells per side.")
    clothed_shape: bool = Field(True, description="Make the clothed surface (else the naked "
                                "fitted body is the result).")
    until: str | None = Field(None, description='Stop after this stage (e.g. "perception" for '
                              "landmarks and the mask only); all stages when empty.")


JobOptions = Annotated[
    MonocularOptions | MultiviewOptions | PartsOptions | MultiPersonOptions | ImageOptions,
    Field(discriminator="kind"),
]
JOB_OPTIONS = TypeAdapter(JobOptions)


class InputFile(BaseModel):
    """One uploaded file, as stored."""

    name: str
    media_type: str
    size: int
    sha256: str


class Artifact(BaseModel):
    """One result file of a job."""

    name: str
    media_type: str
    size: int
    sha256: str
    url: str | None = None


class Job(BaseModel):
    """A job's status as the API returns it."""

    id: str
    kind: JobKind
    state: JobState
    stage: str | None = Field(None, description="The stage running now (or last run).")
    stage_progress: float = Field(0.0, ge=0, le=1, description="Progress of the stage.")
    progress: float = Field(0.0, ge=0, le=1, description="Progress of the whole job.")
    eta_s: float | None = Field(None, description="Estimated seconds to the end.")
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    updated_at: datetime
    worker: str | None = Field(None, description="Name of the worker running the job.")
    attempt: int = 0
    error: ErrorInfo | None = None
    warnings: list[str] = Field(default_factory=list)
    options: dict = Field(default_factory=dict)
    inputs: list[InputFile] = Field(default_factory=list)
    metrics: dict = Field(default_factory=dict, description="Headline metrics once known.")


class JobPage(BaseModel):
    """One page of a key's jobs, newest first."""

    items: list[Job]
    total: int
    offset: int
    limit: int
    next_offset: int | None = None


class ArtifactList(BaseModel):
    items: list[Artifact]
