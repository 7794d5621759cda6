"""Benchmark case generation: complete, deterministic, and consistent with its ground truth."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from worker.bench import metrics as M
from worker.bench.generate import CASES, PRESETS, generate, read_ply, two_people_alone
from worker.bench.scores import GroundTruth
from worker.render import Camera, rasterize, vertex_normals


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench_small")
    timings = generate(out, "small", seed=0)
    return out, timings


def _frames(path):
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        out.append(fr)
    return out


def test_small_preset_writes_every_case(small):
    out, timings = small
    assert set(timings) == set(CASES)
    for case in CASES:
        info = json.loads((out / case / "case.json").read_text())
        assert info["case"] == case and info["clips"]
        for clip in info["clips"]:
            for rel in clip["inputs"]:
                assert (out / case / rel).stat().st_size > 0, rel
            gt = out / case / clip["gt_dir"]
            T = clip["frames"]
            cams = json.loads((gt / "cameras.json").read_text())
            assert cams["units"]["t"] == "metres" and cams["units"]["K"] == "pixels"
            assert [c["name"] for c in cams["cameras"]] == clip["cameras"]
            P = len(clip["people"])
            joints = np.load(gt / "joints3d.npy")
            kps = np.load(gt / "keypoints3d.npy")
            assert joints.shape == ((T, 104, 3) if P == 1 else (P, T, 104, 3))
            assert kps.shape[-2:] == (23, 3)
            assert len(list((gt / "meshes").glob("frame_*.ply"))) == T
            assert len(list((gt / "naked").glob("frame_*.ply"))) == T
            masks = sorted((gt / "masks").rglob("frame_*.png"))
            assert len(masks) == T * len(clip["cameras"])
            for rel in clip["inputs"]:
                if rel.endswith(".mp4"):
                    frames = _frames(out / case / rel)
                    assert len(frames) == T
                    h, w = frames[0].shape[:2]
                    cam = cams["cameras"][0]
                    assert (w, h) == (cam["width"], cam["height"])
    two = np.load(out / "two_people" / "gt" / "joints3d.npy")
    assert two.shape[0] == 2
    # both people are in frame 0's instance mask and the near one occludes the far one later
    masks = sorted((out / "two_people" / "gt" / "masks").glob("*.png"))
    ids = [set(np.unique(cv2.imread(str(p), cv2.IMREAD_UNCHANGED))) for p in masks]
    assert ids[0] == {0, 1, 2}
    far = [int((cv2.imread(str(p), cv2.IMREAD_UNCHANGED) == 2).sum()) for p in masks]
    assert min(far) < 0.6 * max(far)


def test_each_of_the_two_people_alone_is_the_same_person_unoccluded(small):
    """The bench's "same subject fitted alone" clips: each person's mask alone holds all
    their pixels of the two-people clip, and more only where the other hid them."""
    case = small[0] / "two_people"
    clips = two_people_alone(case)
    assert [c["name"] for c in clips] == ["alone_0", "alone_1"]
    assert two_people_alone(case) == clips  # rendered once, then read from case.json
    for k, clip in enumerate(clips):
        assert len(_frames(case / clip["inputs"][0])) == clip["frames"]
        for t in (0, clip["frames"] // 2):
            both = cv2.imread(str(case / "gt" / "masks" / f"frame_{t:04d}.png"),
                              cv2.IMREAD_UNCHANGED)
            alone = cv2.imread(str(case / clip["gt_dir"] / "masks" / f"frame_{t:04d}.png"),
                               cv2.IMREAD_UNCHANGED) > 0
            assert alone[both == k + 1].all() and not alone[both == 0].any()


def test_generation_is_deterministic(small, tmp_path):
    out, _ = small
    generate(tmp_path, "small", seed=0, cases=("self_rotation",))
    a, b = out / "self_rotation", tmp_path / "self_rotation"
    for rel in ("gt/joints3d.npy", "gt/keypoints3d.npy", "gt/meshes/frame_0000.ply",
                "gt/meshes/frame_0007.ply", "gt/naked/frame_0003.ply", "gt/cameras.json",
                "gt/masks/frame_0005.png", "case.json"):
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    fa, fb = _frames(a / "input/video.mp4"), _frames(b / "input/video.mp4")
    assert len(fa) == len(fb) == PRESETS["small"].frames
    for x, y in zip(fa, fb, strict=True):
        np.testing.assert_array_equal(x, y)
    other = tmp_path / "seed1"
    generate(other, "small", seed=1, cases=("self_rotation",))
    assert (other / "self_rotation/gt/meshes/frame_0000.ply").read_bytes() != (
        a / "gt/meshes/frame_0000.ply").read_bytes()


def test_clothed_surface_lies_outside_the_naked_body(small):
    out, _ = small
    gt = out / "self_rotation" / "gt"
    cv, cf = read_ply(gt / "meshes" / "frame_0003.ply")
    nv, nf = read_ply(gt / "naked" / "frame_0003.ply")
    cv, nv = cv.astype(np.float64), nv.astype(np.float64)
    body = cv[: len(nv)]  # displaced body first, then garment shells
    n = vertex_normals(nv, nf)
    along = np.einsum("ij,ij->i", body - nv, n)
    clothed = np.linalg.norm(body - nv, axis=1) > 1e-4
    assert clothed.mean() > 0.3  # this subject wears a top, trousers and long hair
    assert np.all(along[clothed] > 0)
    # and the garment really sits off the skin: its distance to the naked surface
    surf = M.Surface(nv, nf)
    q, d, face = surf.closest(body[clothed])
    side = np.einsum("ij,ij->i", body[clothed] - q, surf.face_normals()[face])
    assert np.mean(side > 0) > 0.98
    assert np.median(d) > 0.004
    # shells (hair) lie outside too
    shell = cv[len(nv):]
    assert len(shell) > 0
    qs, ds, fs = surf.closest(shell)
    assert np.mean(np.einsum("ij,ij->i", shell - qs, surf.face_normals()[fs]) > 0) > 0.95


@pytest.mark.parametrize("case", ["self_rotation", "multiview", "two_people"])
def test_mask_matches_projected_ground_truth_mesh(small, case):
    out, _ = small
    info = json.loads((out / case / "case.json").read_text())
    clip = info["clips"][0]
    gt = out / case / clip["gt_dir"]
    cams = json.loads((gt / "cameras.json").read_text())["cameras"]
    v, f = read_ply(gt / "meshes" / "frame_0000.ply")
    for cam_rec in cams:
        cam = Camera.from_dict(cam_rec)
        sil = rasterize(v, f, cam).mask
        sub = "" if len(cams) == 1 else cam_rec["name"] + "/"
        mask = cv2.imread(str(gt / "masks" / f"{sub}frame_0000.png"), cv2.IMREAD_UNCHANGED)
        assert sil.sum() > 2000
        assert M.silhouette_iou(sil, mask > 0) > 0.98


def test_video_frame_shows_the_person_where_the_mask_is(small):
    out, _ = small
    gt = out / "single_images" / "gt" / "image_00"
    img = cv2.imread(str(out / "single_images" / "input" / "image_00.png"))
    mask = cv2.imread(str(gt / "masks" / "frame_0000.png"), cv2.IMREAD_UNCHANGED) > 0
    # the plain wall is smooth: person pixels differ from the row's wall colour
    wall = np.nanmedian(np.where(mask[..., None], np.nan, img.astype(float)), axis=1)
    diff = np.abs(img - np.nan_to_num(wall)[:, None, :]).max(-1)
    person = diff > 12
    assert M.silhouette_iou(cv2.morphologyEx(person.astype(np.uint8), cv2.MORPH_OPEN,
                                             np.ones((3, 3))), mask) > 0.85
    frames = _frames(out / "self_rotation" / "input" / "video.mp4")
    m0 = cv2.imread(str(out / "self_rotation/gt/masks/frame_0000.png"), 0) > 0
    m6 = cv2.imread(str(out / "self_rotation/gt/masks/frame_0006.png"), 0) > 0
    assert frames[0].shape[:2] == m0.shape and not np.array_equal(m0, m6)



def test_the_true_naked_body_is_the_bar_under_the_clothes(small):
    # the multiview bench's reference row (`suite.true_naked_scores`): the naked body lies
    # on the clothed surface where skin shows and under it elsewhere, so its P2S is small
    # and its Chamfer (the clothes' far side back to the body) is not
    from worker.bench.suite import true_naked_scores

    out, _ = small
    info = json.loads((out / "multiview" / "case.json").read_text())
    clip = info["clips"][0]
    gt = out / "multiview" / clip["gt_dir"]
    cam = Camera.from_dict(json.loads((gt / "cameras.json").read_text())["cameras"][0])
    truth = GroundTruth(gt, cam, np.load(gt / "joints3d.npy").astype(np.float64),
                        float(clip["fps"]))
    s = true_naked_scores(truth, [0, 1])
    assert s["p2s_mm"] < 3.0 and s["chamfer_mm"] > 2 * s["p2s_mm"], s
