"""Lines of output that come from MediaPipe, absl, TF Lite or protobuf, judged on their own
(not by `cli.quiet`'s patterns, which these tests check)."""

from __future__ import annotations

import re

_THIRD_PARTY = re.compile(
    r"inference_feedback_manager|absl::InitializeLog|TensorFlow Lite|XNNPACK|GetPrototype"
    r"|google/protobuf|^\s*[IWEF]\d{4} \d\d:\d\d|\.cc:\d+\]")


def third_party_lines(output: str) -> list[str]:
    """The lines (split on newlines and carriage returns) of `output` that a third-party
    library wrote."""
    return [ln for ln in re.split(r"[\r\n]", output) if _THIRD_PARTY.search(ln)]
