"""Generate the rectifiers' training data and train them (seed 000 Sec. 3.3.2-3.3.3).

    OMP_NUM_THREADS=1 python -m worker.clothing.rectifier.train \
        [--subjects 80] [--epochs 12] [--data var/rectifier] [--out worker/clothing/rectifier]

Two phases, each resumable (run the command again after an interruption):
1. data: one file per random subject under --data (`data.py`: consensus and frame
   samples); subjects already there are skipped.
2. training: the consensus network and the frame network on the subjects found at the
   start of each epoch (so training may run beside a generation that is still going),
   Adam, loss Eq. 3.8 (squared distance of the update to X_GT - X, in mm) plus a
   Laplacian smoothness term on the update (Eq. 3.12's E_lap; the seed's consistency
   term E_2d is left out: our targets are exact registrations); a checkpoint after every
   epoch in --data.
At the end each network is measured on cases it did not see: the bench's own five
subjects (`worker.bench.subjects.default_subjects`, another camera and seed): the mean
distance (mm) of the rest vertices (all, and those the clothes move by over 3 mm) to X_GT
before and after inference (the consensus network from the naked body, after each of 3
steps; the frame network one step from 80 % of the way), written with
`worker.training.write_report` beside the weights (`consensus.json`, `frame.json`).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from worker.bench import subjects as S
from worker.clothing.rectifier import data as D
from worker.clothing.rectifier.net import Rectifier, topology
from worker.clothing.rectifier.solve import CONSENSUS_ITERATIONS, HERE, ITERATIONS, rectify
from worker.training import write_report

FRAMES = 12  # key frames per training clip
HELD_OUT_FRAMES = 16
SMOOTH_WEIGHT = 1.0
CLOTHED_MM = 3.0  # vertices at least this far from X_GT on the naked body are "clothed"
TRAIN_SEED = 1000  # training subjects use seeds TRAIN_SEED + i; held-out ones seed 0


def generate(data: Path, subjects: int, frames: int = FRAMES, log=print) -> None:
    data.mkdir(parents=True, exist_ok=True)
    for i in range(subjects):
        path = data / f"subject_{i:04d}.npz"
        if path.is_file():
            continue
        t0 = time.perf_counter()
        rng = np.random.default_rng(TRAIN_SEED + i)
        sub = D.random_subject(rng, f"train{i}")
        sc = D.scene(sub, rng, frames, TRAIN_SEED + i, perturb=0.05 if i % 2 else 0.0)
        cs = D.consensus_samples(sc)
        fs = D.frame_samples(sc, rng)
        tmp = path.with_suffix(".tmp.npz")
        np.savez_compressed(
            tmp, feats=np.stack([s.feats for s in cs + fs]),
            target=np.stack([s.target for s in cs + fs]),
            kind=np.array([s.kind for s in cs + fs]),
            garments=np.array([g.kind for g in sub.garments]))
        tmp.rename(path)
        log(f"data {path.name}: {[g.kind for g in sub.garments]} "
            f"{time.perf_counter() - t0:.1f} s")


def load_samples(data: Path, kind: str) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    for p in sorted(data.glob("subject_*.npz")):
        if p.name.endswith(".tmp.npz"):
            continue
        z = np.load(p)
        for f, t, k in zip(z["feats"], z["target"], z["kind"], strict=True):
            if k == kind:
                out.append((f, t))
    return out


def loss_fn(u: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(data term, smoothness term) per vertex: Eq. 3.8's distance to X_GT - X as a
    robust mean (sqrt(d^2 + 1) - 1, d in mm: no subject's skirt outweighs the others'
    trousers) and the squared Laplacian of the update (mm^2)."""
    d2 = ((u - target) * 1000).pow(2).sum(1)
    data = (torch.sqrt(d2 + 1.0) - 1.0).mean()
    lu = torch.sparse.mm(topology()["lap"], u) * 1000
    return data, SMOOTH_WEIGHT * lu.pow(2).sum(1).mean()


def train(data: Path, kind: str, epochs: int, seed: int = 0, lr: float = 2e-3,
          log=print) -> tuple[Rectifier, dict]:
    """Train (or resume) one network; returns it and its training numbers."""
    torch.manual_seed(seed)
    net = Rectifier()
    opt = torch.optim.Adam(net.parameters(), lr=lr)
    ckpt = data / f"{kind}.ckpt"
    start, hist = 0, []
    if ckpt.is_file():
        c = torch.load(ckpt, weights_only=False)
        net.load_state_dict(c["net"])
        opt.load_state_dict(c["opt"])
        start, hist = c["epoch"], c["history"]
        log(f"{kind}: resumed after epoch {start}")
    rng = np.random.default_rng(seed)
    samples: list = []
    for ep in range(start, epochs):
        samples = load_samples(data, kind)
        for g in opt.param_groups:  # cosine decay over the epochs
            g["lr"] = lr * 0.5 * (1 + np.cos(np.pi * ep / max(epochs, 1)))
        t0, tot, n = time.perf_counter(), 0.0, 0
        for i in rng.permutation(len(samples)):
            f, t = samples[i]
            opt.zero_grad()
            d, s = loss_fn(net(torch.from_numpy(f)), torch.from_numpy(t))
            (d + s).backward()
            opt.step()
            tot += float(d.detach())
            n += 1
        hist.append(round(tot / max(n, 1), 3))
        torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "epoch": ep + 1,
                    "history": hist}, ckpt)
        log(f"{kind} epoch {ep + 1}/{epochs}: {n} samples, data term {hist[-1]:.2f} mm "
            f"({time.perf_counter() - t0:.0f} s)")
    net.eval()
    samples = samples or load_samples(data, kind)
    with torch.no_grad():
        err = [float(np.linalg.norm(net(torch.from_numpy(f)).numpy() - t, axis=1).mean())
               for f, t in samples]
        start_err = [float(np.linalg.norm(t, axis=1).mean()) for _, t in samples]
    return net, {"epochs": epochs, "training_samples": len(samples),
                 "data_term_mm_per_epoch": hist,
                 "train_vertex_error_mm_before": round(1000 * float(np.mean(start_err)), 2),
                 "train_vertex_error_mm_after": round(1000 * float(np.mean(err)), 2)}


def held_out(consensus: Rectifier, frame: Rectifier, subjects: list[S.Subject] | None = None,
             frames: int = HELD_OUT_FRAMES) -> dict[str, dict]:
    """Mean vertex distance (mm) to X_GT on the bench's subjects, before and after."""
    subjects = S.default_subjects(0) if subjects is None else subjects
    cons: dict = {}
    fr: dict = {}
    for k, sub in enumerate(subjects):
        rng = np.random.default_rng(k)
        sc = D.scene(sub, rng, frames, 0, size=(360, 480))
        rest = sc.avatar.rest_vertices.astype(np.float64)
        naked = np.linalg.norm(rest - sc.target, axis=1)
        clothed = naked > CLOTHED_MM / 1000
        kinds = "+".join(g.kind for g in sub.garments)
        x, per_it = rest.copy(), []
        for _ in range(ITERATIONS):  # one step at a time, to see each
            x = x + rectify(sc.avatar, x, sc.masks, np.arange(frames), consensus, 1).offsets
            e = np.linalg.norm(x - sc.target, axis=1)
            per_it.append([round(1000 * float(e.mean()), 2),
                           round(1000 * float(e[clothed].mean()), 2)])
        cons[f"{sub.name} ({kinds})"] = {
            "naked_mm": round(1000 * float(naked.mean()), 2),
            "clothed_vertices_naked_mm": round(1000 * float(naked[clothed].mean()), 2),
            "rectified_mm": per_it[CONSENSUS_ITERATIONS - 1][0],
            "clothed_vertices_rectified_mm": per_it[CONSENSUS_ITERATIONS - 1][1],
            "iterations": CONSENSUS_ITERATIONS,
            "per_iteration_all_and_clothed_mm": per_it}
        x = rest + 0.8 * (sc.target - rest)
        r1 = rectify(sc.avatar, x, sc.masks, np.array([0]), frame, iterations=1)
        fr[f"{sub.name} ({kinds})"] = {
            "before_mm": round(1000 * float(np.linalg.norm(x - sc.target, axis=1).mean()), 2),
            "after_mm": round(1000 * float(np.linalg.norm(x + r1.offsets - sc.target,
                                                          axis=1).mean()), 2)}
    return {"consensus": cons, "frame": fr}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=80)
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--data", type=Path, default=Path("var/rectifier"))
    ap.add_argument("--out", type=Path, default=HERE)
    ap.add_argument("--held-out", type=int, default=5, help="bench subjects to measure on")
    ap.add_argument("--frames", type=int, default=FRAMES, help="key frames per training clip")
    ap.add_argument("--held-out-frames", type=int, default=HELD_OUT_FRAMES)
    ap.add_argument("--skip-train", action="store_true", help="only generate the data")
    ap.add_argument("--only", choices=("consensus", "frame"),
                    help="train this network only (no held-out run, no weights written)")
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    started = time.perf_counter()
    generate(a.data, a.subjects, a.frames)
    if a.skip_train:
        return
    nets, reports = {}, {}
    for kind in (a.only,) if a.only else ("consensus", "frame"):
        nets[kind], reports[kind] = train(a.data, kind, a.epochs)
    if a.only:
        return
    ho = held_out(nets["consensus"], nets["frame"], S.default_subjects(0)[: a.held_out],
                  a.held_out_frames)
    a.out.mkdir(parents=True, exist_ok=True)
    n_subjects = len([p for p in a.data.glob("subject_*.npz") if ".tmp" not in p.name])
    for kind in ("consensus", "frame"):
        w = a.out / f"{kind}.pt"
        torch.save(nets[kind].state_dict(), w)
        rep = {"network": f"seed 000 gradient rectification network, {kind} stage",
               "command": "python -m worker.clothing.rectifier.train "
                          f"--subjects {n_subjects} --epochs {a.epochs} --frames {a.frames}",
               "training_subjects": n_subjects,
               "units": "mm: mean distance of the rest vertices to the registered clothed "
                        "surface X_GT", **reports[kind], "held_out": ho[kind]}
        write_report(w, rep, started)


if __name__ == "__main__":
    main()
