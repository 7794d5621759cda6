"""Train the view scorer on synthetic multi-view data and measure it.

    OMP_NUM_THREADS=1 python -m worker.multiview.view_scorer.train \
        [--train 1500] [--test 400] [--seed 0]

Writes `view_scorer.npz` (the weights) and `view_scorer.json` beside this file (how it
was trained and the held-out numbers: MPJPE in mm of confidence-weighted DLT, RANSAC and
RANSAC + scorer on test cases drawn with another seed).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from worker.multiview import triangulation
from worker.multiview.view_scorer import model as M
from worker.multiview.view_scorer.features import NUM_FEATURES, features
from worker.multiview.view_scorer.synth import Case, make_case, random_keypoints
from worker.training import write_report

HIDDEN = 32
SCORED = np.array([j for j in range(23) if j not in (19, 20)])  # small toes: no detection


def dataset(cases: list[Case]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Features (N, F), labels (N,) and sample weights (N,) over all confident detections."""
    fs, ys = [], []
    for k in cases:
        X, inl = triangulation.ransac(k.cams, k.xy, k.conf, k.tau)
        f = features(k.cams, k.xy, k.conf, X, inl, k.tau)
        ok = k.conf > 0.1
        fs.append(f[ok])
        ys.append(k.good[ok])
    return np.concatenate(fs), np.concatenate(ys).astype(np.float32), None


def train(f: np.ndarray, y: np.ndarray, steps: int = 1500, seed: int = 0) -> M.ViewScorer:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(NUM_FEATURES, HIDDEN), torch.nn.ReLU(),
                              torch.nn.Linear(HIDDEN, HIDDEN), torch.nn.ReLU(),
                              torch.nn.Linear(HIDDEN, 1))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    ft, yt = torch.tensor(f), torch.tensor(y)
    for _ in range(steps):
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(net(ft)[:, 0], yt)
        loss.backward()
        opt.step()
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    return M.ViewScorer(tuple((m.weight.detach().numpy().T.copy(),
                               m.bias.detach().numpy().copy()) for m in lin))


def evaluate(cases: list[Case], scorer: M.ViewScorer) -> dict:
    """MPJPE (mm, scored joints) of three triangulations over the cases."""
    err = {"dlt": [], "ransac": [], "ransac_scorer": []}
    acc = []
    for k in cases:
        P = triangulation.projections(k.cams)
        plain = triangulation.dlt(P, np.moveaxis(k.xy, 0, 2), np.moveaxis(k.conf, 0, 2))
        Xr, inl, _ = M.triangulate(k.cams, k.xy, k.conf, k.tau, None)
        Xs, _, _ = M.triangulate(k.cams, k.xy, k.conf, k.tau, scorer)
        for name, X in (("dlt", plain), ("ransac", Xr), ("ransac_scorer", Xs)):
            e = np.linalg.norm(X - k.truth, axis=-1)[0, SCORED]
            err[name].append(np.where(np.isfinite(e), e, np.nan))
        p = scorer.score(features(k.cams, k.xy, k.conf, Xr, inl, k.tau))
        ok = k.conf > 0.1
        acc.append(((p >= M.KEEP) == k.good)[ok])
    out = {f"mpjpe_mm_{n}": round(float(np.nanmean(np.concatenate(v)) * 1000), 2)
           for n, v in err.items()}
    for q in (50, 90):
        out |= {f"p{q}_mm_{n}": round(float(np.nanpercentile(np.concatenate(v), q) * 1000), 2)
                for n, v in err.items()}
    out["scorer_accuracy"] = round(float(np.concatenate(acc).mean()), 4)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, default=1500)
    ap.add_argument("--test", type=int, default=400)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=M.WEIGHTS_PATH)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    rng = np.random.default_rng(a.seed)
    tr = [make_case(kp, rng) for kp in random_keypoints(a.train, rng)]
    rng_test = np.random.default_rng(a.seed + 1000)
    te = [make_case(kp, rng_test) for kp in random_keypoints(a.test, rng_test)]
    f, y, _ = dataset(tr)
    scorer = train(f, y, seed=a.seed)
    scorer.save(a.out)
    report = {"train_cases": a.train, "test_cases": a.test, "seed": a.seed,
              "samples": int(len(y)), "good_share": round(float(y.mean()), 4),
              "hidden": HIDDEN, "features": NUM_FEATURES} | evaluate(te, scorer)
    write_report(a.out, report, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
