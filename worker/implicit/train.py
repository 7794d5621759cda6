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

import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from worker.implicit import data
from worker.implicit.net import WEIGHTS, ImplicitNet
from worker.implicit.net import widen_from as net_widen
from worker.training import (
    cached_subject,
    load_cached_subjects,
    resume,
    save_weights,
    train_steps,
    training_parser,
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
    def make(rng: np.random.Generator) -> dict[str, np.ndarray]:
        sub = data.random_subject(rng, f"{split}{i}")
        arrays: dict[str, list[np.ndarray]] = {k: [] for k in
                                               ("image", "grid", "gc", "uv", "extra", "occ")}
        for s in data.photos(sub, views, rng, seed=i):
            gc, uv, extra = s.scene.point_inputs(s.points)
            for k, v in (("image", s.scene.image), ("grid", s.scene.grid), ("gc", gc),
                         ("uv", uv), ("extra", extra), ("occ", s.occupied)):
                arrays[k].append(v)
        return {k: np.stack(v) for k, v in arrays.items()}

    return cached_subject(cache_path(cache, split, seed, i, views), seed, split, i, make)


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
    ap = training_parser(__doc__.splitlines()[0], "doppel-implicit", train_subjects=60,
                         views=4, steps=3000, minutes=25.0, generate_share=0.6)
    ap.set_defaults(out=WEIGHTS.parent)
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
    n, npts = train["occ"].shape

    def batch_loss(g: torch.Generator) -> torch.Tensor:
        b = torch.randint(n, (BATCH,), generator=g)
        p = torch.randint(npts, (BATCH, BATCH_POINTS), generator=g)
        logit = net(train["image"][b], train["grid"][b], _pick(train["gc"], b, p),
                    _pick(train["uv"], b, p), _pick(train["extra"], b, p))
        return F.binary_cross_entropy_with_logits(logit, torch.gather(train["occ"][b], 1,
                                                                      p).float())

    step, train_s = train_steps(net, opt, ckpt, step, steps=a.steps, lr=a.lr,
                                deadline=deadline, seed=a.seed, every=CHECKPOINT_EVERY,
                                t0=t0, loss=batch_loss)
    net.eval()
    report = {
        "seed": a.seed, "steps": step, "views_per_subject": a.views,
        "train_subjects": int(n // a.views), "held_out_subjects": int(len(held["occ"]) //
                                                                      a.views),
        "train": evaluate(net, train), "held_out": evaluate(net, held),
        "held_out_at_start": start, "init": None if a.init is None else str(a.init.name),
        "generate_s": round(gen_s, 1), "train_s": round(train_s, 1),
        "machine": "2-core shared CPU, 1 torch thread",
    }
    save_weights(a.out, net, report, started, "worker.implicit.train", argv)


if __name__ == "__main__":
    main()
