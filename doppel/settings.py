"""The one configuration class of Doppel.

Every field is read from an environment variable named ``DOPPEL_<FIELD>`` (upper case),
e.g. ``DOPPEL_REDIS_URL``; the defaults and their reasons live in `doppel.defaults`.
The README lists every variable.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from doppel import defaults as d


class Settings(BaseSettings):
    """Configuration of the API, the workers and the CLI."""

    model_config = SettingsConfigDict(env_prefix="DOPPEL_", extra="ignore")

    host: str = Field(d.HOST, description="Address the API binds to.")
    port: int = Field(d.PORT, description="Port the API listens on.")
    public_url: str = Field("", description="Base URL clients reach the API at (for links).")

    redis_url: str = Field(d.REDIS_URL, description="Redis URL; empty starts an embedded one.")
    queue_name: str = Field(d.QUEUE_NAME, description="RQ queue the jobs go to.")
    job_timeout_s: int = Field(d.JOB_TIMEOUT_S, description="Longest a job may run.")
    result_ttl_s: int = Field(d.RESULT_TTL_S, description="How long RQ keeps a job's result.")
    failure_ttl_s: int = Field(d.FAILURE_TTL_S, description="How long RQ keeps a failed job.")
    record_ttl_s: int = Field(d.RECORD_TTL_S, description="How long a finished job's record lives.")
    retry_max: int = Field(d.RETRY_MAX, description="Retries of a transient failure.")
    retry_intervals_s: list[int] = Field(
        list(d.RETRY_INTERVALS_S), description="Waits between retries (JSON list)."
    )
    heartbeat_s: float = Field(d.HEARTBEAT_S, description="A running job's liveness beat.")
    heartbeat_ttl_s: int = Field(d.HEARTBEAT_TTL_S, description="A beat's lifetime.")
    reaper_s: float = Field(d.REAPER_S, description="How often lost jobs are looked for.")
    redis_ride_out_s: float = Field(
        d.REDIS_RIDE_OUT_S, description="Redis outage a worker's commands retry through, s."
    )
    scheduler_lock_ttl_s: int = Field(
        d.SCHEDULER_LOCK_TTL_S, description="Retry scheduler's lock; a takeover's bound, s."
    )

    storage_backend: str = Field(d.STORAGE_BACKEND, description='"local" or "s3".')
    storage_dir: Path = Field(Path(d.STORAGE_DIR), description="Root of the local store.")
    s3_endpoint_url: str = Field(d.S3_ENDPOINT_URL, description="S3 endpoint (empty: AWS).")
    s3_public_endpoint_url: str = Field(
        d.S3_PUBLIC_ENDPOINT_URL,
        description="Endpoint clients reach S3 at, for presigned URLs (empty: the same).",
    )
    s3_bucket: str = Field(d.S3_BUCKET, description="S3 bucket; created if missing.")
    s3_region: str = Field(d.S3_REGION, description="S3 region.")
    s3_access_key: str = Field(d.S3_ACCESS_KEY, description="S3 access key id.")
    s3_secret_key: str = Field(d.S3_SECRET_KEY, description="S3 secret key.")
    presign_ttl_s: int = Field(d.PRESIGN_TTL_S, description="Lifetime of presigned URLs.")
    spool_dir: Path = Field(Path(d.SPOOL_DIR), description="Where uploads wait to be probed.")
    work_dir: Path = Field(Path(d.WORK_DIR), description="Workers' local working copies.")

    sweep_s: float = Field(d.SWEEP_S, description="How often the store is swept, s; 0: never.")
    input_retention_s: float = Field(
        d.INPUT_RETENTION_S, description="A finished job's inputs are kept this long, s."
    )
    artifact_retention_s: float = Field(
        d.ARTIFACT_RETENTION_S, description="A finished job's objects and record, s."
    )
    orphan_grace_s: float = Field(
        d.ORPHAN_GRACE_S, description="Objects with no job record are kept this long, s."
    )

    api_key_hashes: list[str] = Field(
        default_factory=list,
        description='SHA-256 hex digests of accepted API keys (JSON list); `doppel keys hash`.',
    )
    max_upload_bytes: int = Field(d.MAX_UPLOAD_BYTES, description="Largest upload, bytes.")
    max_jobs_in_flight: int = Field(d.MAX_JOBS_IN_FLIGHT, description="Per key, queued+running.")
    max_stored_upload_bytes: int = Field(
        d.MAX_STORED_UPLOAD_BYTES, description="Per key, input bytes over all its jobs."
    )
    max_files_per_job: int = Field(d.MAX_FILES_PER_JOB, description="Files in one upload.")
    idempotency_ttl_s: int = Field(d.IDEMPOTENCY_TTL_S, description="Idempotency-Key lifetime.")
    retry_after_s: int = Field(d.RETRY_AFTER_S,
                               description="Retry-After sent with 202 and 503, seconds.")

    # hardening: access and archives
    require_keys: bool = Field(
        d.REQUIRE_KEYS, description="Require API keys from start-up even when none exists "
        "yet (they are required anyway once one exists).")
    zip_max_total_bytes: int = Field(d.ZIP_MAX_TOTAL_BYTES,
                                     description="Largest inflated size of a zip, bytes.")
    zip_max_members: int = Field(d.ZIP_MAX_MEMBERS, description="Most members in a zip.")
    zip_max_image_bytes: int = Field(d.ZIP_MAX_IMAGE_BYTES,
                                     description="Largest inflated image member, bytes.")

    min_video_s: float = Field(d.MIN_VIDEO_S, description="Shortest accepted video, seconds.")
    min_stills: int = Field(d.MIN_STILLS, ge=1, description="Fewest photos around a person "
                            "(monocular job).")
    max_frames: int = Field(d.MAX_FRAMES, description="Frames sampled from a video.")
    max_frame_side: int = Field(d.MAX_FRAME_SIDE, description="Longest frame side, pixels.")
    multiview_frames_mib: int = Field(d.MULTIVIEW_FRAMES_MIB,
                                      description="Multi-view frames' memory budget, MiB.")
    multiview_reaim_cameras: bool = Field(d.MULTIVIEW_REAIM_CAMERAS, description="Multi-view: "
                                          "apply the fit views' camera bundle adjustment "
                                          "in the triangulation stage (always reported).")
    min_image_side: int = Field(d.MIN_IMAGE_SIDE, description="Shortest accepted photo side "
                                "(image job), pixels.")
    implicit_weights: Path | None = Field(None, description="The image job's implicit "
                                          "network weights (None: the shipped ones), e.g. a "
                                          "training run's to bench before shipping them.")
    blur_threshold: float = Field(d.BLUR_THRESHOLD, description="Laplacian variance floor.")
    min_visible_landmarks: float = Field(d.MIN_VISIBLE_LANDMARKS, description="Share visible.")
    min_detection_rate: float = Field(d.MIN_DETECTION_RATE, description="Share of frames.")

    blender: str = Field(d.BLENDER, description="Blender executable (FBX export).")
    blender_timeout_s: float = Field(d.BLENDER_TIMEOUT_S,
                                     description="Longest one Blender run, seconds.")

    device: str = Field(d.DEVICE, description='"auto", "cpu" or "cuda".')
    torch_threads: int = Field(d.TORCH_THREADS, description=(
        "Torch threads; 0 = all cores. On a machine shared with other work, 1 (spinning "
        "threads cost several times the work)."))
    stage_workers: int = Field(d.STAGE_WORKERS, ge=0, description="Processes for the "
                               "clothing stages' and the texture's per-frame work; 0 = one "
                               "per idle core.")

    webhook_secret: str = Field(d.WEBHOOK_SECRET, description="Signs the webhooks of jobs "
                                "made without a key of the keyring (keys off, or keys from "
                                "DOPPEL_API_KEY_HASHES); empty: such jobs get no webhook.")
    webhook_attempts: int = Field(d.WEBHOOK_ATTEMPTS, ge=1, description="Tries per webhook.")
    webhook_backoff_s: float = Field(d.WEBHOOK_BACKOFF_S, gt=0, description="Wait before the "
                                     "first retry, seconds; doubled each time.")
    webhook_timeout_s: float = Field(d.WEBHOOK_TIMEOUT_S, gt=0, description="Time a receiver "
                                     "has to answer, seconds.")
    webhook_poll_s: float = Field(d.WEBHOOK_POLL_S, gt=0, description="How often due "
                                  "webhooks are looked for, seconds.")

    log_level: str = Field(d.LOG_LEVEL, description='"info", or "debug" to also show '
                           "MediaPipe, absl, TF Lite and protobuf logs.")


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read once from the environment."""
    return Settings()
