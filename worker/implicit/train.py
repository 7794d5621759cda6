"""Train the implicit occupancy network: ``python -m worker.implicit.train``.

Reproducible from its seed: the training subjects (`worker.implicit.data.random_subject`,
each from the generator seeded by [seed, i]) and the held-out ones ([seed + 1000, i]: the
network never sees them) are photographed `--views` times each and cached, one file a
subject, under `--cache` (so generating resumes where it stopped). The training then
resumes from `--cache`/checkpoint.pt when there is one, saves a checkpoint every
`CHECKPOINT_EVERY` steps, and stops after `--steps` steps or `--minutes`. At the end the
weights go to `--out`/weights.pt and the numbers to `--out`/weights.json: occupancy IoU on
the training and held-out points, beside the IoU of the fitted body alone (its inside).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from worker.implicit import data
from worker.implicit.net import WEIGHTS, ImplicitNet

CHECKPOINT_EVERY = 200
BATCH = 4  # photos per step
BATCH_POINTS = 2048  # points per photo per step


def subject_file(cache: Path, split: str, seed: int, i: int, views: int) -> Path:
    """Cache one subject's photos (their network inputs, point inputs and occupancy)."""
    path = cache / f"{split}_{seed}_{i:04d}_{views}.npz"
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
    """The split's photos stacked (generated first where not cached; stops generating at
    `deadline`, time.monotonic())."""
    parts = []
    for i in range(count):
        if time.monotonic() > deadline and parts:
            print(f"{split}: out of time after {i} subjects", flush=True)
            break
        with np.load(subject_file(cache, split, seed, i, views)) as z:
            parts.append({k: z[k] for k in z.files})
        if (i + 1) % 10 == 0:
            print(f"{split}: {i + 1}/{count} subjects", flush=True)
    return {k: torch.from_numpy(np.concatenate([p[k] for p in parts])) for k in parts[0]}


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
    ap.add_argument("--lr", type=float, default=2e-3)
    a = ap.parse_args(argv)
    t0 = time.monotonic()
    deadline = t0 + 60 * a.minutes
    torch.manual_seed(a.seed)
    a.cache.mkdir(parents=True, exist_ok=True)
    held = load_split(a.cache, "held", a.seed, a.held_subjects, a.views, deadline)
    train = load_split(a.cache, "train", a.seed, a.train_subjects, a.views,
                       t0 + 0.6 * (deadline - t0))
    gen_s = time.monotonic() - t0
    net = ImplicitNet()
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    ckpt = a.cache / "checkpoint.pt"
    step = 0
    if ckpt.exists():
        state = torch.load(ckpt, map_location="cpu", weights_only=True)
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        step = int(state["step"])
        print(f"resumed at step {step}", flush=True)
    g = torch.Generator().manual_seed(a.seed + step)
    n, npts = train["occ"].shape
    t_train = time.monotonic()
    while step < a.steps and time.monotonic() < deadline:
        b = torch.randint(n, (BATCH,), generator=g)
        p = torch.randint(npts, (BATCH, BATCH_POINTS), generator=g)
        logit = net(train["image"][b], train["grid"][b], _pick(train["gc"], b, p),
                    _pick(train["uv"], b, p), _pick(train["extra"], b, p))
        loss = F.binary_cross_entropy_with_logits(logit, torch.gather(train["occ"][b], 1,
                                                                      p).float())
        opt.zero_grad()
        loss.backward()
        opt.step()
        step += 1
        if step % CHECKPOINT_EVERY == 0:
            torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step},
                       ckpt)
            print(f"step {step} loss {loss.item():.4f} {time.monotonic() - t0:.0f} s",
                  flush=True)
    torch.save({"model": net.state_dict(), "optimizer": opt.state_dict(), "step": step}, ckpt)
    net.eval()
    report = {
        "seed": a.seed, "steps": step, "views_per_subject": a.views,
        "train_subjects": int(n // a.views), "held_out_subjects": int(len(held["occ"]) //
                                                                      a.views),
        "train": evaluate(net, train), "held_out": evaluate(net, held),
        "generate_s": round(gen_s, 1), "train_s": round(time.monotonic() - t_train, 1),
        "machine": "2-core shared CPU, 1 torch thread",
        "command": " ".join(["python -m worker.implicit.train",
                             *(sys.argv[1:] if argv is None else argv)]),
    }
    a.out.mkdir(parents=True, exist_ok=True)
    torch.save({"model": net.state_dict()}, a.out / "weights.pt")
    (a.out / "weights.json").write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps(report, indent=1), flush=True)


if __name__ == "__main__":
    main()
