"""What every kind's state shares: getting a result an earlier stage must have left."""

from __future__ import annotations

from typing import Any, TypeVar

T = TypeVar("T")


def need(value: T | None, what: str) -> T:
    """`value`, which an earlier stage must have set; a clear error when it did not (a
    pipeline that runs a stage without the stages it builds on)."""
    if value is None:
        raise RuntimeError(f"no {what} yet: the stage that makes it has not run")
    return value


class OneCamera:
    """What the states of one uncalibrated camera (a video, a photo) say to the shared
    export stage (`worker.stages.export.Exportable`): it draws on the state's own
    ``frames``, and there are no calibrated cameras to list in ``body.json``."""

    frames: Any

    @property
    def video_frames(self) -> Any:
        return self.frames

    @property
    def camera_records(self) -> list[dict] | None:
        return None
