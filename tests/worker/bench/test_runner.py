"""Benchmark scoring glue with known answers: the ground truth scored against itself."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from api_schemas.kinds import AVAILABLE_KINDS, JobKind
from doppel.settings import Settings
from worker.bench import metrics as M
from worker.bench import subjects as S
from worker.bench.generate import CASES, generate, read_ply
from worker.bench.motion import Rig, self_rotation
from worker.bench.scores import (
    GroundTruth,
    joint_scores,
    silhouette_scores,
    spread,
    surface_distances,
    surface_scores,
    texture_psnr,
)
from worker.bench.suite import (
    BenchReporter,
    case_kind,
    run_bench,
    score_run,
    solver_table,
    timing_table,
)
from worker.body.avatar import Avatar
from worker.body.model import FIT_BONES
from worker.context import JobContext
from worker.render.camera import Camera
from worker.render.raster import rasterize


@pytest.fixture(scope="module")
def case(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    generate(out, "small", seed=0, cases=("self_rotation",))
    case_dir = out / "self_rotation"
    info = json.loads((case_dir / "case.json").read_text())
    return case_dir, info, GroundTruth.load(case_dir, info["clips"][0])


@pytest.fixture(scope="module")
def gt_avatar(case):
    """The true naked body as an Avatar seen by the true camera (the poses of
    `generate.case_self_rotation`, re-posed here with anny)."""
    case_dir, info, truth = case
    T = info["clips"][0]["frames"]
    sub = S.default_subjects(info["seed"])[0]
    tpl = S.build_template(sub, info["seed"])
    m = S.body_model()
    rig = Rig(m.bone_labels, np.zeros((len(m.bone_labels), 3)))
    poses = np.array(self_rotation(rig, T, 1.0), dtype=np.float64)
    poses[:, 0, 2, 3] -= tpl.pose(rig.identity(1))[0].naked[:, 2].min()
    with torch.no_grad():
        out = m(pose_parameters=torch.tensor(poses, dtype=torch.float32),
                phenotype_kwargs=tpl.phenotype.expand(T, -1))
    rest = out["rest_vertices"][0].numpy()
    av = Avatar(
        rest_vertices=rest.astype(np.float32), offsets=np.zeros_like(rest, np.float32),
        faces=m.faces.numpy().astype(np.int64),
        uv=m.texture_coordinates.numpy().astype(np.float32),
        face_uv=m.face_texture_coordinate_indices.numpy().astype(np.int64),
        skin_indices=m.vertex_bone_indices.numpy().astype(np.int64),
        skin_weights=m.vertex_bone_weights.numpy().astype(np.float32),
        bone_labels=list(m.bone_labels), bone_parents=np.asarray(m.bone_parents, np.int64),
        rest_bone_poses=out["rest_bone_poses"][0].double().numpy(),
        bone_poses=out["bone_poses"].double().numpy(), camera=truth.camera,
        frame_indices=np.arange(T), sample_indices=np.arange(T), fps=float(T),
        phenotype=np.asarray(sub.phenotype, np.float32))
    naked0, _ = read_ply(truth.directory / "naked" / "frame_0003.ply")
    assert np.abs(av.posed(3) - naked0).max() < 1e-4  # the test's premise
    return av


def moved(av: Avatar, scale: float, shift: np.ndarray) -> Avatar:
    """The same avatar in a world scaled by `scale` and shifted by `shift` (3,) metres,
    with its camera moved along so that every image stays the same."""
    def tf(P: np.ndarray) -> np.ndarray:
        P = P.copy()
        P[..., :3, 3] = scale * P[..., :3, 3] + shift
        return P

    cam = av.camera
    return dataclasses.replace(
        av, rest_vertices=(scale * av.rest_vertices + shift).astype(np.float32),
        rest_bone_poses=tf(av.rest_bone_poses), bone_poses=tf(av.bone_poses),
        camera=Camera(cam.K, cam.R, scale * cam.t - cam.R @ shift, cam.width, cam.height))


def test_true_naked_body_scores_zero_against_naked_truth(case, gt_avatar):
    _, _, truth = case
    s = surface_scores(gt_avatar, truth, [6], naked_truth=True, samples=4000)
    assert s["p2s_mm"] < 0.05 and s["chamfer_mm"] < 0.05
    assert s["normal_consistency"] > 0.999
    assert s["surface_frames"] == [6]
    j = joint_scores(gt_avatar, truth)
    assert j["mpjpe_mm"] < 1e-3 and j["pa_mpjpe_mm"] < 1e-3
    assert j["joints"] == len(FIT_BONES) and j["joint_frames"] == truth.frames


def test_scale_and_camera_placement_are_factored_out(case, gt_avatar):
    _, _, truth = case
    big = moved(gt_avatar, 1.1, np.array([0.4, -2.0, 0.3]))
    s = surface_scores(big, truth, [4], naked_truth=True, samples=4000)
    assert s["p2s_mm"] < 0.05  # height scaling + translation ICP undo it
    j = joint_scores(big, truth)
    assert j["pa_mpjpe_mm"] < 1e-3
    # root-relative joints are 10% longer: MPJPE is 10% of their mean distance to the root
    sel = [gt_avatar.bone_labels.index(b) for b in FIT_BONES]
    g = truth.joints[:, sel]
    expect = 0.1 * np.linalg.norm(g - g[:, :1], axis=-1).mean() * 1000
    assert j["mpjpe_mm"] == pytest.approx(expect, rel=1e-4)


def test_silhouette_iou_rescales_the_true_masks(case, gt_avatar):
    _, _, truth = case
    frames = [1, 5, 9]
    full = silhouette_scores(gt_avatar, truth, frames)
    assert full["iou_frames"] == frames and len(full["iou_per_frame"]) == 3
    assert 0.8 < full["iou"] < 0.99  # naked body vs clothed, long-haired masks
    exact = truth.mask(5)
    rendered = rasterize(gt_avatar.posed(5), gt_avatar.faces, truth.camera).mask
    assert exact.shape == rendered.shape
    half = dataclasses.replace(gt_avatar, camera=truth.camera.scaled(0.5))
    low = silhouette_scores(half, truth, frames)
    assert half.camera.width == truth.camera.width // 2
    assert low["iou"] == pytest.approx(full["iou"], abs=0.03)


def test_texture_psnr_known_answer(case, gt_avatar):
    _, _, truth = case
    cam = truth.camera
    assert texture_psnr(gt_avatar, [], truth, [0]) is None  # no texture: skipped
    tex = dataclasses.replace(gt_avatar, texture=np.full((64, 64, 3), 100, np.uint8))
    images = [np.full((cam.height, cam.width, 3), 110, np.uint8)] * truth.frames
    assert texture_psnr(tex, images, truth, [0, 3]) == pytest.approx(
        20 * np.log10(255 / 10), abs=1e-6)


def test_score_run_reads_the_context(case, gt_avatar, tmp_path):
    _, _, truth = case
    from api_schemas.jobs import MonocularOptions
    from worker.stages.monocular import MonocularState

    ctx = JobContext("t", MonocularOptions(), [], tmp_path, Settings(),
                     BenchReporter(tmp_path / "out"))
    state = MonocularState(MonocularOptions(), avatar=gt_avatar)
    ctx.metrics["stages"] = {"ingest": {"wall_s": 1.0, "peak_rss_mb": 300.0},
                             "body fit": {"wall_s": 3.0, "peak_rss_mb": 900.0}}
    ctx.metrics["input"] = {"duration_s": 2.0}
    ctx.metrics["total_wall_s"] = 4.0
    # a truth whose "clothed" surface is the naked body: the avatar matches it exactly
    naked = tmp_path / "naked_gt"
    naked.mkdir()
    for sub, target in (("meshes", "naked"), ("masks", "masks")):
        (naked / sub).symlink_to(truth.directory / target)
    s = score_run(ctx, state, dataclasses.replace(truth, directory=naked), surface_frames=2,
                  surface_samples=2000)
    assert s["surface_frames"] == [0, truth.frames - 1]
    assert s["p2s_mm"] < 0.05 and s["chamfer_mm"] < 0.05
    # no consensus shape ran: the frames it would hold out are scored
    assert s["iou_frames"] and 0 not in s["iou_frames"]
    assert s["mpjpe_mm"] < 1e-3 and s["peak_rss_mb"] == 900.0 and s["runtime_s"] == 4.0
    ctx.metrics["consensus_shape"] = {"held_out_frames": [2, 7]}
    again = score_run(ctx, state, truth, surface_frames=0)
    assert again["iou_frames"] == [2, 7] and again["p2s_mm"] is None
    t = timing_table([("self_rotation/naked", s)])
    assert "| self_rotation/naked | 1.0 " in t and "| 2.0 " in t and " 900.0 " in t


def test_surface_distances_equal_the_metrics(case, gt_avatar):
    _, _, truth = case
    gv, gf = truth.mesh(7)
    gf = gf[:4000]  # parts of both surfaces keep it quick: the first faces of each, with
    pf = gt_avatar.faces[:3000]  # only the vertices those faces use on the avatar's side
    used, pf = np.unique(pf, return_inverse=True)
    pf = pf.reshape(-1, 3)
    pv = truth.camera.to_camera(gt_avatar.posed(7))[used] + [0.003, -0.002, 0.01]
    got = surface_distances(pv, pf, gv, gf, samples=500, seed=3)
    assert got[0] == pytest.approx(M.point_to_surface_mean(pv, gv, gf), rel=1e-12)
    assert got[1] == pytest.approx(M.chamfer(pv, pf, gv, gf, 500, 3), rel=1e-12)
    assert got[2] == pytest.approx(M.normal_consistency(pv, pf, gv, gf, 500, 3), rel=1e-12)
    assert got[0] > 5.0  # shifted by ~1 cm


def test_spread():
    assert spread(12, 5).tolist() == [0, 3, 6, 8, 11]
    assert spread(3, 5).tolist() == [0, 1, 2] and spread(0, 5).size == 0


def test_every_generated_case_maps_to_a_job_kind(case):

    _, info, _ = case
    assert case_kind(info) == "monocular"
    kinds = {c: case_kind({"case": c}) for c in CASES}
    assert set(kinds.values()) <= {k.value for k in JobKind}
    assert [c for c, k in kinds.items() if k == "monocular"] == ["self_rotation", "walking"]
    # unknown names fall back to the layout
    assert case_kind({"case": "x", "clips": [{"cameras": ["a", "b"], "inputs": []}]}) == \
        "multiview"
    assert case_kind({"case": "x", "clips": [{"inputs": ["input/a.png"]}]}) == "image"


def test_unsupported_kinds_get_rows_and_no_run(tmp_path, capsys, monkeypatch):
    import worker.bench.suite as suite

    # every case's kind is built now: take one away to see the bench skip it
    monkeypatch.setattr(suite, "AVAILABLE_KINDS", AVAILABLE_KINDS - {JobKind.parts})
    cases = tmp_path / "cases"
    unsupported = [c for c in CASES if case_kind({"case": c}) not in suite.AVAILABLE_KINDS]
    assert unsupported
    for c in unsupported:
        (cases / c).mkdir(parents=True)
        (cases / c / "case.json").write_text(json.dumps({"case": c, "clips": []}))
    assert run_bench(cases, tmp_path / "out", Settings(), real={}) == 0
    printed = capsys.readouterr().out
    doc = json.loads((tmp_path / "out" / "scores.json").read_text())
    assert [s["case"] for s in doc["cases"]] == sorted(unsupported)
    for s in doc["cases"]:
        assert s["method"] == f"not supported ({case_kind({'case': s['case']})})"
        assert f"| {s['case']}" in printed
    assert "not supported (parts)" in printed
    assert (tmp_path / "out" / "report.md").is_file()


def test_missing_cases_tell_the_user_to_generate(tmp_path, capsys):
    assert run_bench(tmp_path / "nowhere", tmp_path / "out", Settings(), real={}) == 2
    assert "doppel bench generate" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert run_bench(tmp_path / "empty", tmp_path / "out", Settings(), real={}) == 2


def test_the_solver_table_pairs_learned_with_classical_on_the_same_case():
    rows = [
        {"case": "walking", "method": "full, learned", "solver": "learned",
         "pa_mpjpe_mm": 33.5, "iou": 0.9, "body_fit_cpu_s": 30.0},
        {"case": "walking", "method": "full, classical", "solver": "classical",
         "pa_mpjpe_mm": 32.4, "iou": 0.91, "body_fit_cpu_s": 60.0},
        {"case": "walking", "method": "naked, learned", "solver": "learned",
         "pa_mpjpe_mm": 40.0, "body_fit_cpu_s": 30.0},  # no classical run: no line
        {"case": "walk", "method": "real, classical", "solver": "classical", "iou": 0.82,
         "keypoint_error_px_mean": 6.2, "body_fit_cpu_s": 40.0},
        {"case": "walk", "method": "real, learned", "solver": "learned", "iou": 0.83,
         "keypoint_error_px_mean": 5.2, "body_fit_cpu_s": 10.0},
        {"case": "multiview", "method": "full"},  # no solver: not compared
    ]
    lines = solver_table(rows).splitlines()
    assert len(lines) == 4, lines
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    assert cells[0] == ["walking", "full", "33.500", "32.400", "0.900", "0.910", "-", "-",
                        "30.000", "60.000", "0.500"]
    assert cells[1] == ["walk", "real", "-", "-", "0.830", "0.820", "5.200", "6.200",
                        "10.000", "40.000", "0.250"]
