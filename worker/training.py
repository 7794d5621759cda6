"""What the shipped networks' training scripts share: the training data cached one file
per generated subject and loaded back (`load_cached_subjects`), and at the end the
training and held-out numbers written beside the weights (``<weights>.json``) and
printed (`write_report`)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def write_report(weights: Path, report: dict, started: float) -> None:
    """Add ``wall_s`` (seconds since `started`, a `time.perf_counter()` reading) to
    `report`, write it as JSON beside `weights` (same name, ``.json``) and print it."""
    report["wall_s"] = round(time.perf_counter() - started, 1)
    text = json.dumps(report, indent=1)
    Path(weights).with_suffix(".json").write_text(text + "\n")
    print(text)


def load_cached_subjects(cached: Callable[[int], Path], make: Callable[[int], Path],
                         count: int, deadline: float, label: str) -> dict[str, Any]:
    """Subjects 0..count-1 of a split, their arrays concatenated along the first axis as
    torch tensors (one per key of the subjects' ``.npz`` files). `make(i)` generates and
    caches subject i when `cached(i)` (its file) does not exist yet and returns the file;
    after `deadline` (a `time.monotonic()` reading) only subjects already cached are
    loaded. Prints a line every 10 subjects; exits when none could be loaded."""
    import numpy as np
    import torch

    parts = []
    for i in range(count):
        if time.monotonic() > deadline and not cached(i).exists():
            continue
        with np.load(make(i)) as z:
            parts.append({k: z[k] for k in z.files})
        if len(parts) % 10 == 0:
            print(f"{label}: {len(parts)} subjects ready (of {i + 1})", flush=True)
    if not parts:
        raise SystemExit(f"{label}: no subjects cached under {cached(0).parent} and no time "
                         "to make any")
    return {k: torch.from_numpy(np.concatenate([p[k] for p in parts])) for k in parts[0]}


def resume(checkpoint: Path, net: Any, optimizer: Any, weights_only: bool = True) -> int:
    """Load a training run's network and optimiser state from `checkpoint` when it exists
    (and say so); returns the step it reached, 0 for a new run. weights_only=False for an
    optimiser state that holds numpy scalars (our own file)."""
    import torch

    if not checkpoint.exists():
        return 0
    state = torch.load(checkpoint, map_location="cpu", weights_only=weights_only)
    net.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    print(f"resumed at step {int(state['step'])}", flush=True)
    return int(state["step"])


def save_checkpoint(checkpoint: Path, net: Any, optimizer: Any, step: int) -> None:
    """What `resume` reads back."""
    import torch

    torch.save({"model": net.state_dict(), "optimizer": optimizer.state_dict(),
                "step": step}, checkpoint)


def cosine_lr(optimizer: Any, base: float, done: float) -> None:
    """Set the learning rate on a cosine from `base` (done = 0) to 5 % of it (done >= 1)."""
    import math

    lr = base * (0.05 + 0.475 * (1 + math.cos(math.pi * min(done, 1.0))))
    for group in optimizer.param_groups:
        group["lr"] = lr
