"""Jobs as the API shows them: kinds, states, per-kind options, status and artifacts."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Annotated, Literal
from urllib.parse import urlsplit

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

    webhook: str | None = Field(None, max_length=2000, description="A web address (http:// or "
                                "https://) that is sent the job, signed, when it ends.")

    @field_validator("webhook")
    @classmethod
    def _webhook_is_http(cls, url: str | None) -> str | None:
        """An absolute http(s) URL with a host; nothing else is ever called."""
        if not url:
            return None
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError("must be an http:// or https:// URL with a host")
        return url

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


ExportFormat = Literal["glb", "fbx", "bvh", "vrm"]
EXPORT_FILES: dict[str, str] = {"glb": "avatar.glb", "fbx": "avatar.fbx", "bvh": "motion.bvh",
                                "vrm": "avatar.vrm"}  # the file each format is published as


def person_files(k: int) -> dict[str, str]:
    """The file each format is published as for person k of a multi_person job."""
    return {f: f"person_{k}.{f}" for f in EXPORT_FILES}


_FORMATS_HELP = ('Avatar files to make besides the rest: "glb" (avatar.glb, always made: '
                 'the viewer shows it), "fbx" (avatar.fbx for Blender, Unity, Unreal, Maya), '
                 '"bvh" (motion.bvh, the captured motion alone), "vrm" (avatar.vrm, VRM 1.0 '
                 "for VTuber apps).")
_SKELETON_HELP = ('The skeleton of the rigged files: "anny" (104 bones, the body model\'s '
                  'own) or "mixamo" (Mixamo\'s 52 standard bones and names, so Mixamo '
                  "animations and retargeting tools apply).")


def _formats_field():
    return Field(default_factory=lambda: ["glb"], min_length=1, max_length=4,
                 description=_FORMATS_HELP)


def _skeleton_field():
    return Field("anny", description=_SKELETON_HELP)


def _solver_field(default: str = "classical"):
    return Field(default, description='How the body is fitted: "classical" (hand-set joint '
                 'limits, 220 steps) or "learned" (a pose prior learned from real motion '
                 "capture, 85 steps with a faster body-shape step; on the real test clips "
                 "it fits one person in one video a little closer in half the time).")


class _Formats(BaseModel):
    """The export options of the kinds that make one avatar."""

    @field_validator("formats", check_fields=False)
    @classmethod
    def _unique(cls, formats: list[str]) -> list[str]:
        if len(set(formats)) != len(formats):
            raise ValueError("each format at most once")
        return formats


class MonocularOptions(_Formats, _Options):
    """One video of one person: turning round on the spot, or moving."""

    kind: Literal["monocular"] = "monocular"
    max_frames: int = Field(120, ge=4, le=1000, description="How many frames of the video "
                            "to use (more: slower, steadier).")
    focal_length_px: float | None = Field(
        None, gt=0, description="The camera's focal length in pixels, if you know it "
        "(else it is estimated)."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Texture image size, "
                                                   "pixels per side.")
    consensus_shape: bool = Field(True, description="Shape the clothes and hair onto the "
                                  "body from the video's outlines (off: the bare body shape "
                                  "is the result).")
    frame_refinement: bool = Field(True, description="Fit the surface to every frame's outline "
                                   "too, for the per-frame meshes (slower).")
    wrinkles: bool = Field(False, description="Add the clothes' folds from the surface "
                           "directions a network reads off the frames, on a finer mesh "
                           "(slower; the files get four times the triangles; so far the "
                           "directions it reads are too rough to help, so it is off).")
    clothing_solver: Literal["classical", "learned"] = Field(
        "classical", description='How the clothes are shaped from the outlines: '
        '"classical" (a step-by-step fit of the outlines) or "learned" (a network trained '
        "on synthetic clothed people: one step, about twice as fast, it also fills in the "
        "parts no frame shows; on real video its outlines match less well so far).")
    outline_side: int | None = Field(
        None, ge=64, le=4096, description="Compare the clothes' outlines with the video's at "
        "most this many pixels on the longer side (faster on large videos, a little less "
        "exact); empty: at the video's own size.")
    fps: float | None = Field(None, gt=0, le=1000, description="For a zip of frames that is a "
                              "video: its frame rate. Without it, a zip of images (or several "
                              "photos) is taken as photos around the person, not a video.")
    formats: list[ExportFormat] = _formats_field()
    skeleton: Literal["anny", "mixamo"] = _skeleton_field()
    solver: Literal["learned", "classical"] = _solver_field("learned")
    until: str | None = Field(None, description='Stop after this step (e.g. "perception" for '
                              "the body landmarks and outlines only); all steps when empty.")


class MultiviewOptions(_Formats, _Options):
    """Several cameras filming the same person at once, with their calibration."""

    kind: Literal["multiview"] = "multiview"
    calibration: str | None = Field(None, description="File name of the camera calibration "
                                    "(when the upload holds several text files).")
    max_frames: int = Field(30, ge=1, le=1000, description="How many frames of each camera's "
                            "video to use.")
    held_out_view: int | None = Field(None, ge=0, description="A camera (its number in upload "
                                      "order, from 0) left out of the fit and used to check "
                                      "the result instead.")
    texture_size: Literal[256, 512, 1024, 2048] = Field(1024, description="Texture image "
                                                        "size, pixels per side.")
    deformation: bool = Field(True, description="Shape the clothes and hair onto the body "
                              "from the cameras' outlines (off: the bare body shape is the "
                              "result).")
    synchronize: bool = Field(False, description="Line up cameras that did not start at the "
                              "same moment (up to 0.2 s apart; slower). Off: the videos are "
                              "taken as already in step.")
    formats: list[ExportFormat] = _formats_field()
    skeleton: Literal["anny", "mixamo"] = _skeleton_field()
    solver: Literal["learned", "classical"] = _solver_field()
    until: str | None = Field(None, description='Stop after this step (e.g. "triangulation" '
                              "for the 3D joints only); all steps when empty.")


class PartsOptions(_Options):
    """A body video plus close-ups of the head and hands, made into one avatar."""

    kind: Literal["parts"] = "parts"
    body: str | None = Field(None, description="File name of the body video.")
    head: str | None = Field(None, description="File name of the head video.")
    hands: list[str] = Field(default_factory=list, description="File names of the hand "
                             "videos or photos.")
    max_frames: int = Field(120, ge=4, le=1000, description="How many frames of the body "
                            "video to use (more: slower, steadier).")
    head_max_frames: int = Field(60, ge=2, le=1000, description="How many frames of the head "
                                 "video to use (every other one shapes the head, the rest "
                                 "check it).")
    hand_max_frames: int = Field(30, ge=1, le=1000, description="How many frames of each "
                                 "hand video to use.")
    focal_length_px: float | None = Field(
        None, gt=0, description="The body camera's focal length in pixels, if you know it "
        "(else it is estimated)."
    )
    head_focal_length_px: float | None = Field(
        None, gt=0, description="The head camera's focal length in pixels, if you know it."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Texture image size, "
                                                   "pixels per side.")
    consensus_shape: bool = Field(True, description="Shape the clothes and hair onto the "
                                  "body from the body video's outlines (off: the bare body "
                                  "shape is the base).")
    frame_refinement: bool = Field(True, description="Fit the surface to every body frame's "
                                   "outline too, for the per-frame meshes (slower).")
    formats: list[ExportFormat] = _formats_field()
    skeleton: Literal["anny", "mixamo"] = _skeleton_field()
    solver: Literal["learned", "classical"] = _solver_field()
    until: str | None = Field(None, description='Stop after this step (e.g. "head fit"); '
                              "all steps when empty.")


class MultiPersonOptions(_Formats, _Options):
    """One video with several people in it: an avatar of each."""

    kind: Literal["multi_person"] = "multi_person"
    max_people: int = Field(4, ge=1, le=16, description="Most people to make avatars of; "
                            "the most visible are kept and a warning says how many were not.")
    max_frames: int = Field(120, ge=4, le=1000, description="How many frames of the video "
                            "to use (more: slower, steadier).")
    focal_length_px: float | None = Field(
        None, gt=0, description="The camera's focal length in pixels, if you know it "
        "(else it is estimated)."
    )
    texture_size: Literal[512, 1024, 2048] = Field(1024, description="Texture image size "
                                                   "per person, pixels per side.")
    consensus_shape: bool = Field(True, description="Shape each person's clothes and hair "
                                  "onto their body (off: the bare body shapes are the "
                                  "result).")
    formats: list[ExportFormat] = Field(
        default_factory=lambda: ["glb"], min_length=1, max_length=4,
        description='Files to make of each person besides the rest: "glb" '
        "(person_<k>.glb, always made, and scene.glb with everybody), \"fbx\" "
        "(person_<k>.fbx for Blender, Unity, Unreal, Maya), \"bvh\" (person_<k>.bvh, the "
        "person's captured motion alone), \"vrm\" (person_<k>.vrm, VRM 1.0 for VTuber "
        "apps).")
    skeleton: Literal["anny", "mixamo"] = _skeleton_field()
    solver: Literal["learned", "classical"] = _solver_field()
    until: str | None = Field(None, description='Stop after this step (e.g. "perception" for '
                              "everyone's landmarks and outlines only); all steps when empty.")


class ImageOptions(_Formats, _Options):
    """One photo of a person."""

    kind: Literal["image"] = "image"
    focal_length_px: float | None = Field(
        None, gt=0, description="The camera's focal length in pixels, if you know it "
        "(else it is estimated)."
    )
    texture_size: Literal[256, 512, 1024, 2048] = Field(1024, description="Texture image "
                                                        "size, pixels per side.")
    method: Literal["classical", "implicit"] = Field(
        "classical", description='How the clothes are shaped: "classical" pushes the body\'s '
        "surface out to the person's outline in the photo; \"implicit\" lets a trained "
        "network guess the clothed shape (can look rougher).")
    resolution: Literal[64, 96, 128, 256] = Field(96, description="Detail of the \"implicit\" "
                                                  "method's surface: grid cells along the "
                                                  "body (96 is about 2 cm).")
    clothed_shape: bool = Field(True, description="Shape the clothes and hair (off: the bare "
                                "body shape is the result).")
    formats: list[ExportFormat] = _formats_field()
    skeleton: Literal["anny", "mixamo"] = _skeleton_field()
    solver: Literal["learned", "classical"] = _solver_field()
    until: str | None = Field(None, description='Stop after this step (e.g. "perception" for '
                              "the body landmarks and outline only); all steps when empty.")


JobOptions = Annotated[
    MonocularOptions | MultiviewOptions | PartsOptions | MultiPersonOptions | ImageOptions,
    Field(discriminator="kind"),
]
JOB_OPTIONS = TypeAdapter(JobOptions)


def option_path(loc: tuple, kind: object) -> tuple:
    """A validation error's location as the user wrote it: without the kind that pydantic
    puts first for a tagged union (``("monocular", "max_frames")`` -> ``("max_frames",)``)."""
    return loc[1:] if loc and loc[0] == kind and len(loc) > 1 else loc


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


class WebhookDelivery(BaseModel):
    """One attempt at a job's webhook."""

    at: datetime
    attempt: int = Field(description="1 for the first try.")
    status_code: int | None = Field(None, description="The receiver's HTTP status; none "
                                    "when it could not be reached.")
    error: str | None = Field(None, description="Why the attempt failed; none on a 2xx.")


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
    webhook_deliveries: list[WebhookDelivery] = Field(
        default_factory=list, description="Each attempt at options.webhook, oldest first.")


class JobPage(BaseModel):
    """One page of a key's jobs, newest first."""

    items: list[Job]
    total: int
    offset: int
    limit: int
    next_offset: int | None = None


class ArtifactList(BaseModel):
    items: list[Artifact]
