"""The hand fit on a rendered hand clip with curled fingers (the bench's renderer), and its
texture patch."""

from dataclasses import replace

import numpy as np
import pytest

# measured on this clip (2 frames, fingers curled 30 degrees, the quick config below):
# P2S 3.2 mm (the straight rest hand: 7.7 mm), reprojection 0.48 px, mask IoU 0.89 / 0.96;
# the texture patch saw 16 % of the hand's texels (one side, two frames), its colour 6
# levels off the hand's pixels
P2S_FLOOR_MM = 4.5
REPROJECTION_FLOOR_PX = 1.2
IOU_FLOOR = 0.8


@pytest.fixture(scope="module")
def fitted():
    from worker.bench.hands import render_hand_clip
    from worker.fitting.hands import CONFIG, fit_hand
    from worker.perception.hands import detect_hand

    clip = render_hand_clip(frames=2, side="R", curl_deg=30.0)
    det = detect_hand(clip.images, "R")
    quick = replace(CONFIG, iters=(100, 150, 80, 80))
    return clip, fit_hand(clip.images, det, phenotype=clip.phenotype, config=quick)


def test_fit_hand_recovers_curled_fingers_under_the_measured_floor(fitted):
    from worker.bench.hands import hand_surface_scores
    from worker.fitting.hands import hand_region

    clip, fit = fitted
    T = len(fit.frames)
    S = len(hand_region("R")[0])
    assert T == 2 and fit.side == "R" and fit.scale == 1.0
    assert fit.finger_rotations.shape == (T, 15, 3, 3) and fit.vertices.shape == (T, S, 3)
    assert fit.offsets.shape == (S, 3) and fit.bone_labels[0] == "finger1-1.R"
    assert np.allclose(fit.finger_rotations @ fit.finger_rotations.transpose(0, 1, 3, 2),
                       np.eye(3), atol=1e-4)
    scores = hand_surface_scores(fit, clip.naked[fit.frames])
    assert scores["hands_p2s_mm"] < P2S_FLOOR_MM < scores["rest_hand_p2s_mm"]
    assert fit.reprojection_px.max() < REPROJECTION_FLOOR_PX
    assert fit.mask_iou.min() > IOU_FLOOR
    # the fingers bent: each curled finger's middle joint turned by more than 10 degrees
    ang = np.degrees(np.arccos(np.clip((np.trace(fit.finger_rotations, axis1=2, axis2=3)
                                        - 1) / 2, -1, 1)))
    assert (ang[:, [4, 7, 10, 13]] > 10).all()


def test_hand_texture_patch_holds_the_hands_colours(fitted):
    from worker.texture.hand import bake_hand_texture

    clip, fit = fitted
    tex = bake_hand_texture(fit, clip.images, size=256)
    assert tex.texture.shape == (256, 256, 3) and tex.island.any()
    assert not (tex.weight[~tex.island] > 0).any() and tex.seen_share > 0.1
    seen = tex.texture[tex.weight > 0].astype(float).mean(0)
    hand = np.concatenate([im[m > 0] for im, m in zip(clip.images, fit.masks, strict=True)])
    assert np.abs(seen - hand.astype(float).mean(0)).max() < 12
