"""Train the learned pose prior on the CMU motions and measure it on held-out motions.

    OMP_NUM_THREADS=1 python -m worker.body.motion_prior.train \
        [--data ../shared/data/motion/cmu_asfamc] [--components 8] [--step 4]

Retargets every motion to anny (`worker.body.motion_prior.retarget`, every `step`-th
frame of 120 fps), holds out `HELD_OUT` (one per subject), fits a full-covariance
Gaussian mixture by EM and writes `pose_gmm.npz` (weights) and `pose_gmm.json` beside this
file: frames, mean log-likelihood per frame (nats) on the training and held-out frames,
and the same for the rest pose and for held-out frames with 10 degrees of noise per bone.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from worker.body.motion_prior import asfamc
from worker.body.motion_prior.gmm import WEIGHTS_PATH, PoseGMM
from worker.body.motion_prior.retarget import motions, retarget
from worker.training import write_report

DATA = Path(__file__).resolve().parents[4] / "shared" / "data" / "motion" / "cmu_asfamc"
HELD_OUT = ("01_14", "02_10", "03_04")
REG = 0.05**2  # covariance floor (rad^2): bones CMU never moves keep a stiff ~3 degree spread


def load(data: Path, step: int, names: tuple[str, ...] | None = None,
         ) -> dict[str, np.ndarray]:
    """Per motion, its retargeted frames (F, 35 * 3) rotation vectors."""
    out = {}
    skeletons: dict[Path, asfamc.Skeleton] = {}
    for name, asf, amc in motions(data):
        if names is not None and name not in names:
            continue
        sk = skeletons.setdefault(asf, asfamc.read_asf(asf))
        r = retarget(sk, asfamc.read_amc(amc), step=step)
        out[name] = r.rotvecs.reshape(len(r.rotvecs), -1)
    return out


def _log_comp(x: np.ndarray, means: np.ndarray, chol: np.ndarray, w: np.ndarray) -> np.ndarray:
    z = np.einsum("nkd,kde->nke", x[:, None] - means[None], chol)
    logdet = np.log(np.diagonal(chol, axis1=-2, axis2=-1)).sum(-1)
    return np.log(w) + logdet - 0.5 * (z**2).sum(-1) - 0.5 * x.shape[1] * np.log(2 * np.pi)


def fit_gmm(x: np.ndarray, k: int, iters: int = 100, seed: int = 0) -> PoseGMM:
    """EM for a full-covariance mixture of k Gaussians over x (N, D), k-means++ start."""
    rng = np.random.default_rng(seed)
    n, d = x.shape
    centres = [x[rng.integers(n)]]
    for _ in range(1, k):
        d2 = np.min([((x - c) ** 2).sum(1) for c in centres], 0)
        centres.append(x[rng.choice(n, p=d2 / d2.sum())])
    resp = np.eye(k)[np.argmin([((x - c) ** 2).sum(1) for c in centres], 0)]
    for _ in range(iters):
        nk = resp.sum(0) + 1e-9
        w = nk / n
        means = resp.T @ x / nk[:, None]
        chol = np.empty((k, d, d))
        for j in range(k):
            xc = x - means[j]
            cov = (resp[:, j, None] * xc).T @ xc / nk[j] + REG * np.eye(d)
            # precision P = cov^-1 = L L^T with L lower: L = inv(chol(cov))^T
            c = np.linalg.cholesky(cov)
            chol[j] = np.linalg.inv(c).T
        lc = _log_comp(x, means, chol, w)
        m = lc.max(1, keepdims=True)
        resp = np.exp(lc - m)
        resp /= resp.sum(1, keepdims=True)
    return PoseGMM(w, means, chol)


def evaluate(gmm: PoseGMM, train: np.ndarray, test: np.ndarray, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    noisy = test + rng.normal(0, np.radians(10) / np.sqrt(3), test.shape)
    return {"loglik_train": round(float(gmm.log_likelihood(train).mean()), 2),
            "loglik_held_out": round(float(gmm.log_likelihood(test).mean()), 2),
            "loglik_held_out_10deg_noise": round(float(gmm.log_likelihood(noisy).mean()), 2),
            "loglik_rest_pose": round(float(gmm.log_likelihood(np.zeros_like(test[:1]))[0]), 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--components", type=int, default=8)
    ap.add_argument("--step", type=int, default=4)
    ap.add_argument("--iters", type=int, default=100)
    ap.add_argument("--motions", nargs="*", help="Only these motions (and the held-out).")
    ap.add_argument("--out", type=Path, default=WEIGHTS_PATH)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    names = tuple(a.motions) + HELD_OUT if a.motions else None
    data = load(a.data, a.step, names)
    train = np.concatenate([v for k, v in data.items() if k not in HELD_OUT])
    test = np.concatenate([v for k, v in data.items() if k in HELD_OUT])
    gmm = fit_gmm(train, a.components, a.iters)
    gmm.save(a.out)
    report = {"motions_train": sorted(k for k in data if k not in HELD_OUT),
              "motions_held_out": list(HELD_OUT), "frames_train": int(len(train)),
              "frames_held_out": int(len(test)), "fps": 120 / a.step,
              "components": a.components, "dims": int(train.shape[1]), "em_iters": a.iters,
              "covariance_floor_rad2": REG} | evaluate(gmm, train, test)
    write_report(a.out, report, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
