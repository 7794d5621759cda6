"""Train the learned start on CMU motion seen through random cameras and measure it on
held-out motions.

    OMP_NUM_THREADS=1 python -m worker.fitting.learned_start.train \
        [--data ../shared/data/motion/cmu_asfamc] [--samples 40000] [--steps 3000]

Training poses: every `step`-th frame of the prior's training motions
(`worker.body.motion_prior.train.HELD_OUT` are held out), each seen once with random
evidence (`synth.make_batch`). Writes `start.npz` and `start.json` beside this file: on
the held-out motions' evidence, the mean bone rotation error (degrees), the root
orientation error (degrees) and the root-relative keypoint error (mm, the true root and
phenotype), against the classical start (rest pose, root from the world landmarks'
torso).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import roma
import torch

from worker.body import model as body
from worker.body.motion_prior import asfamc
from worker.body.motion_prior.retarget import motions, retarget
from worker.body.motion_prior.train import DATA, HELD_OUT
from worker.fitting.learned_start import model as M
from worker.fitting.learned_start.synth import Batch, make_batch, pose_keypoints
from worker.training import write_report


def load_poses(data: Path, step: int, names: tuple[str, ...] | None = None,
               ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per motion, (rotvecs (F, 35, 3), root rotation vectors (F, 3))."""
    out, skeletons = {}, {}
    for name, asf, amc in motions(data):
        if names is not None and name not in names:
            continue
        sk = skeletons.setdefault(asf, asfamc.read_asf(asf))
        r = retarget(sk, asfamc.read_amc(amc), step=step)
        out[name] = (r.rotvecs, r.root)
    return out


def _loss(out: torch.Tensor, rv: torch.Tensor, R: torch.Tensor) -> torch.Tensor:
    prv, pR = M.decode(out)
    return ((prv - rv) ** 2).sum((-1, -2)).mean() + ((pR - R) ** 2).sum((-1, -2)).mean()


def train(b: Batch, steps: int, seed: int = 0, batch: int = 512) -> M.LearnedStart:
    torch.manual_seed(seed)
    net = M.net()
    f = torch.tensor(M.features(b.xy, b.conf, b.world))
    rv, R = torch.tensor(b.rotvecs), torch.tensor(b.root_cam)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps)
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        i = torch.randint(len(f), (batch,), generator=g)
        opt.zero_grad()
        _loss(net(f[i]), rv[i], R[i]).backward()
        opt.step()
        sched.step()
    return M.LearnedStart(net)


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    c = (np.einsum("...ij,...ij->...", Ra, Rb) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def evaluate(b: Batch, start: M.LearnedStart) -> dict:
    """Held-out errors of the learned start and of the classical one."""
    from worker.fitting.monocular import torso_rotation

    rv, Rc = start.predict(b.xy, b.conf, b.world)
    rot = lambda v: roma.rotvec_to_rotmat(torch.tensor(v, dtype=torch.float64)).numpy()  # noqa: E731
    bone_l = _angle_deg(rot(rv), rot(b.rotvecs)).mean()
    bone_c = _angle_deg(np.eye(3), rot(b.rotvecs)).mean()
    root_l = _angle_deg(Rc, b.root_cam)
    root_c = _angle_deg(torso_rotation(b.world), b.root_cam)
    A = body.ANNY_TO_CAMERA
    true_root = roma.rotmat_to_rotvec(torch.tensor(A.T @ b.root_cam, dtype=torch.float64)).numpy()
    pheno = np.full(6, 0.5)

    def kp_err(pose: np.ndarray) -> float:
        k = pose_keypoints(pose, true_root, pheno)
        t = pose_keypoints(b.rotvecs, true_root, pheno)
        k -= k[:, [11, 12]].mean(1, keepdims=True)
        t -= t[:, [11, 12]].mean(1, keepdims=True)
        return float(np.linalg.norm(k - t, axis=-1).mean() * 1000)

    return {"bone_error_deg_learned": round(float(bone_l), 2),
            "bone_error_deg_rest": round(float(bone_c), 2),
            "root_error_deg_learned_mean": round(float(root_l.mean()), 2),
            "root_error_deg_learned_p90": round(float(np.percentile(root_l, 90)), 2),
            "root_error_deg_torso_mean": round(float(root_c.mean()), 2),
            "root_error_deg_torso_p90": round(float(np.percentile(root_c, 90)), 2),
            "keypoint_error_mm_learned": round(kp_err(rv), 1),
            "keypoint_error_mm_rest": round(kp_err(np.zeros_like(rv)), 1)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--samples", type=int, default=40000)
    ap.add_argument("--test", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--motions", nargs="*", help="Only these motions (and the held-out).")
    ap.add_argument("--out", type=Path, default=M.WEIGHTS_PATH)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    names = tuple(a.motions) + HELD_OUT if a.motions else None
    data = load_poses(a.data, a.step, names)
    rng = np.random.default_rng(a.seed)

    def draw(keys: list[str], n: int) -> Batch:
        rv = np.concatenate([data[k][0] for k in keys])
        root = np.concatenate([data[k][1] for k in keys])
        i = rng.choice(len(rv), n, replace=n > len(rv))
        return make_batch(rv[i], root[i], rng)

    tr = draw([k for k in data if k not in HELD_OUT], a.samples)
    te = draw([k for k in data if k in HELD_OUT], a.test)
    start = train(tr, a.steps, a.seed)
    start.save(a.out)
    report = {"motions_held_out": list(HELD_OUT), "samples": a.samples, "test": a.test,
              "steps": a.steps, "frame_step": a.step, "hidden": M.HIDDEN,
              "seed": a.seed} | evaluate(te, start)
    write_report(a.out, report, t0)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
