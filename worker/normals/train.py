"""Train the normal estimator: ``python -m worker.normals.train``.

Reproducible from its seed: the training subjects (`worker.normals.data.random_subject`,
each from the generator seeded by [seed, i]) and the held-out ones ([seed + 1000, i]: the
network never sees them) are rendered `--views` times each and cached, one file a subject,
under `--cache` (so generating resumes where it stopped; `--generate-only` just fills the
cache, to run beside other work). The training resumes from `--cache`/checkpoint.pt when
there is one, saves a checkpoint every `CHECKPOINT_EVERY` steps, and stops after
`--steps` steps or `--minutes`. At the end the weights go to `--out`/weights.pt and the
numbers to `--out`/weights.json (`worker.training.write_report`): the mean angular error
(degrees) over the person's pixels on the training and held-out views, beside the same
error of the true naked body's normals and of the stand-in fitted body's
(`worker.normals.data`). The checkpoint is tied to the network's shape: delete it after
changing `worker.normals.net`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from worker.normals import data
from worker.normals.net import WEIGHTS, NormalNet, inputs
from worker.training import (
    cached_subject,
    load_cached_subjects,
    resume,
    save_weights,
    train_steps,
    training_parser,
)

DATA_VERSION = 1  # bumped when what a cached view holds changes
CHECKPOINT_EVERY = 50
BATCH = 8
KEYS = ("rgb", "mask", "normals", "naked", "fitted")


def cache_path(cache: Path, split: str, seed: int, i: int, views: int) -> Path:
    """Where one subject's cached views live."""
    return cache / f"v{DATA_VERSION}_{split}_{seed}_{i:04d}_{views}.npz"


def subject_file(cache: Path, split: str, seed: int, i: int, views: int) -> Path:
    """Render and cache one subject's views (unless cached already)."""
    def make(rng: np.random.Generator) -> dict[str, np.ndarray]:
        vs = data.views(data.random_subject(rng, f"{split}{i}"), views, rng, seed=i)
        return {k: np.stack([getattr(v, k) for v in vs]) for k in KEYS}

    return cached_subject(cache_path(cache, split, seed, i, views), seed, split, i, make)


def load_split(cache: Path, split: str, seed: int, count: int, views: int,
               deadline: float) -> dict[str, torch.Tensor]:
    """The split's views stacked (see `worker.training.load_cached_subjects`)."""
    return load_cached_subjects(lambda i: cache_path(cache, split, seed, i, views),
                                lambda i: subject_file(cache, split, seed, i, views),
                                count, deadline, split)


def angle_deg(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Angles (B, S, S) in degrees between normal maps a, b (B, 3, S, S); a zero vector
    (no normal) counts as the camera-facing (0, 0, -1)."""
    def fill(n: torch.Tensor) -> torch.Tensor:
        n = n.float()
        empty = n.norm(dim=1, keepdim=True) < 0.5
        facing = torch.zeros_like(n)
        facing[:, 2] = -1
        return torch.where(empty, facing, torch.nn.functional.normalize(n, dim=1))
    return torch.rad2deg(torch.acos((fill(a) * fill(b)).sum(1).clamp(-1, 1)))


@torch.no_grad()
def evaluate(net: NormalNet, d: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean angular error (degrees) over the person's pixels of the network, the true
    naked body and the stand-in fitted body against the true clothed surface's normals;
    also the share of person pixels the network gets within 20 degrees."""
    err = {"net": [], "naked": [], "fitted": []}
    for s in range(0, len(d["rgb"]), 16):
        sl = slice(s, s + 16)
        m = d["mask"][sl] > 0
        pred = net(inputs(d["rgb"][sl], d["mask"][sl]))
        for k, n in (("net", pred), ("naked", d["naked"][sl]), ("fitted", d["fitted"][sl])):
            err[k].append(angle_deg(n, d["normals"][sl])[m])
    e = {k: torch.cat(v) for k, v in err.items()}
    return {"mean_angle_deg": round(e["net"].mean().item(), 2),
            "mean_angle_deg_true_naked_body": round(e["naked"].mean().item(), 2),
            "mean_angle_deg_fitted_body": round(e["fitted"].mean().item(), 2),
            "within_20_deg": round((e["net"] < 20).float().mean().item(), 3),
            "views": int(len(d["rgb"])), "pixels": int(len(e["net"]))}


def loss_fn(pred: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean (1 - cos) plus L1 over the person's pixels: pred, truth (B, 3, S, S), mask
    (B, S, S)."""
    m = mask.float()
    t = truth.float()
    cos = (pred * t).sum(1)
    l1 = (pred - t).abs().sum(1)
    return (((1 - cos) + 0.5 * l1) * m).sum() / m.sum().clamp(min=1)


def augment(b: dict[str, torch.Tensor], g: torch.Generator) -> dict[str, torch.Tensor]:
    """A batch mirrored left-right at random (normals' x negated) with its colours
    scaled per channel (0.7..1.3) and offset (-20..20 of 255)."""
    out = dict(b)
    flip = torch.rand(len(b["rgb"]), generator=g) < 0.5
    for k in KEYS:
        x = out[k]
        out[k] = torch.where(flip.view(-1, *([1] * (x.dim() - 1))), x.flip(-1), x)
    for k in ("normals", "naked", "fitted"):
        x = out[k].float().clone()
        x[flip, 0] = -x[flip, 0]
        out[k] = x
    gain = 0.7 + 0.6 * torch.rand(len(b["rgb"]), 3, 1, 1, generator=g)
    off = 40 * torch.rand(len(b["rgb"]), 3, 1, 1, generator=g) - 20
    out["rgb"] = (out["rgb"].float() * gain + off).clamp(0, 255)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = training_parser(__doc__.splitlines()[0], "doppel-normals", train_subjects=100,
                         views=6, steps=1500, minutes=45.0, generate_share=0.35)
    ap.set_defaults(out=WEIGHTS.parent)
    ap.add_argument("--generate-only", action="store_true",
                    help="only fill the cache (held-out first), for --generate-minutes")
    a = ap.parse_args(argv)
    started = time.perf_counter()
    t0 = time.monotonic()
    deadline = t0 + 60 * a.minutes
    torch.manual_seed(a.seed)
    a.cache.mkdir(parents=True, exist_ok=True)
    gen_m = 0.35 * a.minutes if a.generate_minutes is None else a.generate_minutes
    held = load_split(a.cache, "held", a.seed, a.held_subjects, a.views, deadline)
    train = load_split(a.cache, "train", a.seed, a.train_subjects, a.views, t0 + 60 * gen_m)
    gen_s = time.monotonic() - t0
    if a.generate_only:
        print(f"cached: {len(train['rgb'])} training views, {len(held['rgb'])} held-out, "
              f"{gen_s:.0f} s")
        return
    net = NormalNet()
    opt = torch.optim.Adam(net.parameters(), lr=a.lr)
    ckpt = a.cache / f"checkpoint_v{DATA_VERSION}.pt"
    # our own file, whose optimiser state may hold numpy scalars (from runs before
    # cosine_lr's float): not loadable with weights_only
    step = resume(ckpt, net, opt, weights_only=False)
    n = len(train["rgb"])

    def batch_loss(g: torch.Generator) -> torch.Tensor:
        idx = torch.randint(n, (BATCH,), generator=g)
        b = augment({k: train[k][idx] for k in KEYS}, g)
        return loss_fn(net(inputs(b["rgb"], b["mask"])), b["normals"], b["mask"])

    step, train_s = train_steps(net, opt, ckpt, step, steps=a.steps, lr=a.lr,
                                deadline=deadline, seed=a.seed, every=CHECKPOINT_EVERY,
                                t0=t0, loss=batch_loss)
    net.eval()
    sub = torch.arange(0, n, max(1, n // 120))  # the training numbers on up to 120 views
    report = {
        "seed": a.seed, "steps": step, "batch": BATCH, "crop_px": int(train["rgb"].shape[-1]),
        "views_per_subject": a.views, "train_subjects": int(n // a.views),
        "held_out_subjects": int(len(held["rgb"]) // a.views),
        "train": evaluate(net, {k: v[sub] for k, v in train.items()}),
        "held_out": evaluate(net, held),
        "generate_s": round(gen_s, 1), "train_s": round(train_s, 1),
        "machine": "2-core CPU shared by five sessions, 1 torch thread",
    }
    save_weights(a.out, net, report, started, "worker.normals.train", argv)


if __name__ == "__main__":
    main()
