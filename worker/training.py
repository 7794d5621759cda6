"""What the shipped networks' training scripts share: their command line
(`training_parser`), the training data cached one file per generated subject and loaded
back (`load_cached_subjects`), the resumable, time-limited Adam loop on a cosine schedule
(`train_steps`), and at the end the training and held-out numbers written beside the
weights (``<weights>.json``) and printed (`write_report`)."""

from __future__ import annotations

import argparse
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


def cached_subject(path: Path, seed: int, split: str, i: int,
                   make: Callable[[Any], dict[str, Any]]) -> Path:
    """Subject i of a split cached at `path` (a ``.npz``): when not there yet, `make(rng)`
    generates its arrays (name -> array, stacked over its views) from the subject's own
    generator (seeded by the run's seed, held-out splits offset by 1000, and i), written
    to a temporary file and renamed, so an interrupted run never leaves half a file.
    Returns the path."""
    import numpy as np

    if path.exists():
        return path
    arrays = make(np.random.default_rng([seed + (1000 if split == "held" else 0), i]))
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.rename(path)
    return path


def save_weights(out: Path, net: Any, report: dict, started: float, module: str,
                 argv: list[str] | None) -> None:
    """Write the trained network as ``out/weights.pt`` and its report beside it
    (`write_report`), with the command that trained it (``python -m <module> <argv>``,
    argv None: this process's own arguments)."""
    import sys

    import torch

    report["command"] = " ".join(["python -m " + module,
                                  *(sys.argv[1:] if argv is None else argv)])
    out.mkdir(parents=True, exist_ok=True)
    torch.save({"model": net.state_dict()}, out / "weights.pt")
    write_report(out / "weights.pt", report, started)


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


def cosine_lr(optimizer: Any, base: float, done: float, floor: float = 0.05) -> None:
    """Set the learning rate on a cosine from `base` (done = 0) to `floor` of it
    (done >= 1)."""
    import math

    lr = base * (floor + 0.5 * (1 - floor) * (1 + math.cos(math.pi * min(done, 1.0))))
    for group in optimizer.param_groups:
        group["lr"] = lr


def training_parser(description: str, cache: str, *, train_subjects: int, views: int,
                    steps: int, minutes: float, generate_share: float
                    ) -> argparse.ArgumentParser:
    """The options every training script takes, with its own defaults: the cache folder
    (``~/.cache/<cache>``), output folder (``--out``, default: beside the shipped weights,
    set by the caller), seed, subjects and views, steps, the wall-clock limit, the share
    of it spent generating training subjects, and the starting learning rate."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--cache", type=Path, default=Path.home() / ".cache" / cache)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-subjects", type=int, default=train_subjects)
    ap.add_argument("--held-subjects", type=int, default=10)
    ap.add_argument("--views", type=int, default=views)
    ap.add_argument("--steps", type=int, default=steps)
    ap.add_argument("--minutes", type=float, default=minutes, help="wall-clock limit, all in")
    ap.add_argument("--generate-minutes", type=float, default=None,
                    help=f"stop generating training subjects after this (default "
                         f"{generate_share:g} of --minutes); cached ones still load")
    ap.add_argument("--lr", type=float, default=2e-3,
                    help="the start; cosine decay to 5 %% over --steps or the run's time")
    return ap


def train_steps(net: Any, optimizer: Any, checkpoint: Path, step: int, *, steps: int,
                lr: float, deadline: float, seed: int, every: int, t0: float,
                loss: Callable[[Any], Any]) -> tuple[int, float]:
    """Adam from `step` (what `resume` returned) until `steps` or `deadline` (a
    `time.monotonic()` reading), the learning rate on `cosine_lr` from `lr` over the steps
    or over this run's time when it ends first; `loss(generator)` draws a batch (with a
    torch generator seeded by seed + step, so a resumed run draws new batches) and returns
    its loss. A checkpoint and a line (seconds since `t0`) every `every` steps and at the
    end. Returns (the step reached, seconds trained)."""
    import torch

    net.train()
    g = torch.Generator().manual_seed(seed + step)
    t_train = time.monotonic()
    while step < steps and time.monotonic() < deadline:
        done = max(step / steps, (time.monotonic() - t_train) / max(deadline - t_train, 1))
        cosine_lr(optimizer, lr, done)
        value = loss(g)
        optimizer.zero_grad()
        value.backward()
        optimizer.step()
        step += 1
        if step % every == 0:
            save_checkpoint(checkpoint, net, optimizer, step)
            print(f"step {step} loss {value.item():.4f} {time.monotonic() - t0:.0f} s",
                  flush=True)
    save_checkpoint(checkpoint, net, optimizer, step)
    return step, time.monotonic() - t_train
