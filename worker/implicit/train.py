"""Train the implicit occupancy network: ``python -m worker.implicit.train``.

Reproducible from its seed: the training subjects (`worker.implicit.data.random_subject`,
each from the generator seeded by [seed, i]) and the held-out ones ([seed + 1000, i]: the
network never sees them) are photographed `--views` times each and cached, one file a
subject, under `--cache` (so generating resumes where it stopped). The training then
resumes from `--cache`/checkpoint.pt when there is one, saves a checkpoint every
`CHECKPOINT_EVERY` steps, and stops after `--steps` steps or `--minutes`. At the end the
weights go to `--out`/weights.pt and the numbers to `--out`/weights.json
(`worker.training.write_report`): occupancy IoU on the training and held-out points,
beside the IoU of the fitted body alone (its inside). The checkpoint is tied to the
network's shape: delete it after changing `worker.implicit.net`.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from worker.implicit import data
from worker.implicit.net import WEIGHTS, ImplicitNet
from worker.implicit.net import widen_from as net_widen
from worker.training import (
    cosine_lr,
    load_cached_subjects,
    resume,
    save_checkpoint,
    write_report,
)

DATA_VERSION = 2  # bumped when what a cached photo holds changes (2: RGB, normals, fit errors)
CHECKPOINT_EVERY = 200
BATCH = 4  # photos per step
BATCH_POINTS = 2048  # points per photo per step


def cache_path(cache: Path, split: str, seed: int, i: int, views: int) -> Path:
    """Where one subject's cached photos live."""
    return cache / f"v{DATA_VERSION}_{split}_{seed}_{i:04d}_{views}.npz"


def subject_file(cache: Path, split: str, seed: int, i: int, views: int) -> Path:
    """Cache one subject's photos (their network inputs, point inputs and occupancy)."""
    path = cache_path(cache, split, seed, i, views)
    if path.exists():
        return path
    rng = np.random.default_rng([seed + (1000 if split == "held" else 0), i])
    sub = data.random_subject(rng, f"{split}{i}")
    arrays: dict[str, list[np.ndarray]] = {k: [] for k in
                                           ("image", "grid", "gc", "uv", "extra", "occ")}
    for s in data.photos(sub, views, rng, seed=i):
        gc, uv, extra = s.scene.point_inputs(s.points)
        for k, v in (("image", s.scene.image), ("grid", s.scene.grid), ("gc", gc), ("uv", uv),
                     ("extra", extra), ("occ", s.occupied)):
            arrays[k].append(v)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, **{k: np.stack(v) for k, v in arrays.items()})
    tmp.rename(path)
    return path


def load_split(cache: Path, split: str, seed: int, count: int, views: int,
               deadline: float) -> dict[str, torch.Tensor]:
    """The split's photos stacked (see `worker.training.load_cached_subjects`)."""
    return load_cached_subjects(lambda i: cache_path(cache, split, seed, i, views),
                                lambda i: subject_file(cache, split, seed, i, views),
                                count, deadline, split)


def _pick(x: torch.Tensor, b: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """x[b] (B, N, C) at the points p (B, M): (B, M, C)."""
    return torch.gather(x[b], 1, p[..., None].expand(-1, -1, x.shape[-1]))


def iou(pred: torch.Tensor, truth: torch.Tensor) -> float:
    inter = (pred & truth).sum().item()
    union = (pred | truth).sum().item()
    return inter / max(union, 1)


@torch.no_grad()
def evaluate(net: ImplicitNet, d: dict[str, torch.Tensor]) -> dict[str, float]:
    """Occupancy IoU of the network (logit > 0) and of the fitted body alone on every
    point of the split's photos, and the network's mean binary cross-entropy."""
    preds, loss = [], 0.0
    for s in range(0, len(d["image"]), 16):
        sl = slice(s, s + 16)
        logit = net(d["image"][sl], d["grid"][sl], d["gc"][sl], d["uv"][sl], d["extra"][sl])
        loss += F.binary_cross_entropy_with_logits(logit, d["occ"][sl].float(),
                                                   reduction="sum").item()
        preds.append(logit > 0)
    pred = torch.cat(preds)
    occ = d["occ"]
    return {"iou": round(iou(pred, occ), 4),
            "iou_fitted_body": round(iou(d["extra"][..., 0] < 0, occ), 4),
            "bce": round(loss / occ.numel(), 4), "photos": int(len(occ)),
            "points": int(occ.numel())}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path.home() / ".cache" / "doppel-implicit")
    ap.add_argument("--out", type=Path, default=WEIGHTS.parent)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--train-subjects", type=int, default=60)
    ap.add_argument("--held-subjects", type=int, default=10)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--minutes", type=float, default=25.0, help="wall-clock limit, all in")
    ap.add_argument("--generate-minutes", type=float, default=None,
                    help="stop generating training subjects after this (default 0.6 of "
                         "--minutes); cached ones still load")
    ap.add_argument("--lr", type=float, default=2e-3,
                    help="the start; cosine decay to 5 %% over --steps or the run's time")
    ap.add_argument("--init", type=Path, default=None,
                    help="start from these weights (of a network with fewer image "
                         "channels: widened with zeros, see net.widen_from)")
    a = ap.parse_args(argv)
    started = time.perf_counter()
    t0 = time.monotonic()
    deadline = t0 + 60 * a.minutes
    torch.manual_seed(a.seed)
    a.cache.mkdir(parents=True, exist_ok=True)
    held = load_split(a.cache, "held", a.seed, a.held_subjects, a.views, deadline)
    gen_m = 0.6 * a.minutes if a.generate_minutes is None else a.generate_minutes
    train = load_split(a.cache, "train", a.seed, a.train_subjects, a.views, t0 + 60 * gen_m)
    gen_s = time.monotonic() - t0
    net = ImplicitNet()
    if a.init is not None:
        print("widened from", a.init, net_widen(net, a.init), flush=True)
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    ckpt = a.cache / f"checkpoint_v{DATA_VERSION}.pt"
    step = resume(ckpt, net, opt)
    start = evaluate(net.eval(), held) if step == 0 else None  # the start's held-out IoU
    net.train()
    g = torch.Generator().manual_seed(a.seed + step)
    n, npts = train["occ"].shape
    t_train = time.monotonic()
    while step < a.steps and time.monotonic() < deadline:
        b = torch.randint(n, (BATCH,), generator=g)
        p = torch.randint(npts, (BATCH, BATCH_POINTS), generator=g)
        # cosine from lr to 5 % of it over --steps, or over this run's time when it ends first
        done = max(step / a.steps, (time.monotonic() - t_train) / max(deadline - t_train, 1))
        cosine_lr(opt, a.lr, done)
        logit = net(train["image"][b], train["grid"][b], _pick(train["gc"], b, p),
                    _pick(train["uv"], b, p), _pick(train["extra"], b, p))
        loss = F.binary_cross_entropy_with_logits(logit, torch.gather(train["occ"][b], 1,
                                                                      p).float())
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % CHECKPOINT_EVERY == 0:
            save_checkpoint(ckpt, net, opt, step)
            print(f"step {step} loss {loss.item():.4f} {time.monotonic() - t0:.0f} s",
                  flush=True)
    save_checkpoint(ckpt, net, opt, step)
    net.eval()
    report = {
        "seed": a.seed, "steps": step, "views_per_subject": a.views,
        "train_subjects": int(n // a.views), "held_out_subjects": int(len(held["occ"]) //
                                                                      a.views),
        "train": evaluate(net, train), "held_out": evaluate(net, held),
        "held_out_at_start": start, "init": None if a.init is None else str(a.init.name),
        "generate_s": round(gen_s, 1), "train_s": round(time.monotonic() - t_train, 1),
        "machine": "2-core shared CPU, 1 torch thread",
        "command": " ".join(["python -m worker.implicit.train",
                             *(sys.argv[1:] if argv is None else argv)]),
    }
    a.out.mkdir(parents=True, exist_ok=True)
    torch.save({"model": net.state_dict()}, a.out / "weights.pt")
    write_report(a.out / "weights.pt", report, started)


if __name__ == "__main__":
    main()
