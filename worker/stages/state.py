"""What every kind's state shares: getting a result an earlier stage must have left."""

from __future__ import annotations

from typing import TypeVar

T = TypeVar("T")


def need(value: T | None, what: str) -> T:
    """`value`, which an earlier stage must have set; a clear error when it did not (a
    pipeline that runs a stage without the stages it builds on)."""
    if value is None:
        raise RuntimeError(f"no {what} yet: the stage that makes it has not run")
    return value
