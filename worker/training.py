"""What every shipped network's training script does at its end: the training and
held-out numbers written beside the weights (``<weights>.json``) and printed."""

from __future__ import annotations

import json
import time
from pathlib import Path


def write_report(weights: Path, report: dict, started: float) -> None:
    """Add ``wall_s`` (seconds since `started`, a `time.perf_counter()` reading) to
    `report`, write it as JSON beside `weights` (same name, ``.json``) and print it."""
    report["wall_s"] = round(time.perf_counter() - started, 1)
    text = json.dumps(report, indent=1)
    Path(weights).with_suffix(".json").write_text(text + "\n")
    print(text)
