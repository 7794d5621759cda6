"""Stable error codes, the API's one JSON error shape, and the exception that carries them.

Every 4xx/5xx answer of the API is ``{"error": {"code", "message", "hint"}}``; a failed job
shows the same object under ``error``.
"""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel


class ErrorCode(StrEnum):
    """Codes clients may branch on. Never renamed once published."""

    # request and access
    unauthorized = "unauthorized"
    not_found = "not_found"
    invalid_options = "invalid_options"
    invalid_request = "invalid_request"
    payload_too_large = "payload_too_large"
    quota_exceeded = "quota_exceeded"
    too_many_jobs = "too_many_jobs"
    kind_not_available = "kind_not_available"
    conflict = "conflict"
    # media
    no_files = "no_files"
    empty_file = "empty_file"
    unsupported_media = "unsupported_media"
    undecodable_media = "undecodable_media"
    video_too_short = "video_too_short"
    too_few_stills = "too_few_stills"  # photos around a person: fewer than a fit needs
    too_blurry = "too_blurry"
    image_too_small = "image_too_small"  # a photo under the shortest side a fit needs
    no_person = "no_person"
    person_not_in_view = "person_not_in_view"
    no_hand = "no_hand"  # a hand video or photo in which no hand was found
    # multi-view captures
    invalid_calibration = "invalid_calibration"  # the calibration file cannot be read
    calibration_mismatch = "calibration_mismatch"  # views and calibrated cameras differ
    frame_count_mismatch = "frame_count_mismatch"  # the views are not the same length
    inconsistent_calibration = "inconsistent_calibration"  # numbers that cannot be right
    # part close-ups (parts jobs)
    invalid_parts = "invalid_parts"  # a part's video missing, given twice, or a file unnamed
    no_face = "no_face"  # no face found in the head video
    # running
    cancelled = "cancelled"
    worker_lost = "worker_lost"
    timeout = "timeout"
    transient_failure = "transient_failure"
    internal = "internal"
    unavailable = "unavailable"


# The HTTP status an error code answers with when the API raises it.
HTTP_STATUS: dict[ErrorCode, int] = {
    ErrorCode.unauthorized: 401,
    ErrorCode.not_found: 404,
    ErrorCode.invalid_options: 422,
    ErrorCode.invalid_request: 400,
    ErrorCode.payload_too_large: 413,
    ErrorCode.quota_exceeded: 413,
    ErrorCode.too_many_jobs: 429,
    ErrorCode.kind_not_available: 422,
    ErrorCode.conflict: 409,
    ErrorCode.no_files: 422,
    ErrorCode.empty_file: 422,
    ErrorCode.unsupported_media: 415,
    ErrorCode.undecodable_media: 422,
    ErrorCode.video_too_short: 422,
    ErrorCode.too_few_stills: 422,
    ErrorCode.too_blurry: 422,
    ErrorCode.image_too_small: 422,
    ErrorCode.no_person: 422,
    ErrorCode.person_not_in_view: 422,
    ErrorCode.no_hand: 422,
    ErrorCode.invalid_calibration: 422,
    ErrorCode.calibration_mismatch: 422,
    ErrorCode.frame_count_mismatch: 422,
    ErrorCode.inconsistent_calibration: 422,
    ErrorCode.invalid_parts: 422,
    ErrorCode.no_face: 422,
    ErrorCode.cancelled: 409,
    ErrorCode.worker_lost: 500,
    ErrorCode.timeout: 500,
    ErrorCode.transient_failure: 503,
    ErrorCode.internal: 500,
    ErrorCode.unavailable: 503,
}


class ErrorInfo(BaseModel):
    """What went wrong, in words a user can act on."""

    code: ErrorCode
    message: str
    hint: str = ""
    field: str | None = None
    job_id: str | None = None


def error_record(code: ErrorCode, message: str, hint: str = "") -> dict:
    """An `ErrorInfo` as a job record stores it (JSON-ready, empty fields left out): the one
    way a failed or cancelled job's ``error`` is written."""
    return ErrorInfo(code=code, message=message, hint=hint).model_dump(mode="json",
                                                                       exclude_none=True)


class ErrorResponse(BaseModel):
    """The body of every error answer."""

    error: ErrorInfo


class DoppelError(Exception):
    """An error with a stable code; raised by stages and the API alike."""

    def __init__(
        self,
        code: ErrorCode,
        message: str,
        hint: str = "",
        *,
        field: str | None = None,
        job_id: str | None = None,
    ) -> None:
        super().__init__(message)
        self.info = ErrorInfo(code=code, message=message, hint=hint, field=field, job_id=job_id)

    @property
    def code(self) -> ErrorCode:
        return self.info.code

    @property
    def status(self) -> int:
        return HTTP_STATUS.get(self.info.code, 500)


class TransientError(Exception):
    """A failure worth retrying: storage or Redis hiccups, never bad input."""
