"""The consensus shape on a synthetic clip with a known answer: a naked anny body turning
once in front of a fixed camera, its masks the silhouettes of the same body wearing a known
offset field (3 cm on the torso, 2.5 cm on the thighs, nothing elsewhere)."""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import numpy as np
import pytest

from tests.helpers.avatars import (
    anny_avatar,
    normal_offsets,
    part_thickness,
    silhouettes,
    turning_poses,
)
from worker.body.avatar import Avatar
from worker.clothing import offsets
from worker.clothing.consensus import (
    MAX_MATCH_SHARE,
    consensus,
    ious,
    polish_translation,
    split_frames,
)
from worker.render.camera import look_at_camera
from worker.render.raster import rasterize, vertex_normals

FRAMES = 8  # split_frames(8): keys 0, 2, 5, 7; held out 1, 3, 4, 6
THICKNESS = {"torso": 0.03, "upperleg": 0.025}


def naked(frames: int = FRAMES, start_deg: float = 0.0) -> Avatar:
    """The fitted body: anny at phenotype 0.5, 160 x 224 px camera 3 m in front."""
    cam = look_at_camera([0.0, -3.0, 0.1], [0.0, 0.0, 0.0], 160, 224, fov_y_deg=45.0)
    return anny_avatar(turning_poses(frames, start_deg), cam, fps=10.0)


@dataclass
class Fit:
    """The naked input (with copies of what must not change), the truth, the masks and
    the consensus answer."""

    av: Avatar
    offsets_before: np.ndarray
    poses_before: np.ndarray
    thickness: np.ndarray  # (V,) true offset along the rest normals, metres
    masks: np.ndarray
    keys: np.ndarray
    held: np.ndarray
    out: Avatar
    progress: list[float]


@functools.lru_cache(maxsize=1)
def fit() -> Fit:
    av = naked()
    thick = part_thickness(av, THICKNESS)
    masks = silhouettes(replace(av, offsets=normal_offsets(av, thick)))
    keys, held = split_frames(av.num_frames)
    seen: list[float] = []
    before = av.offsets.copy(), av.bone_poses.copy()
    out = consensus(av, masks, keys, progress=seen.append)
    return Fit(av, *before, thick, masks, keys, held, out, seen)


def test_split_frames_spreads_keys_and_holds_the_rest_out():
    keys, held = split_frames(FRAMES)
    assert keys.tolist() == [0, 2, 5, 7] and held.tolist() == [1, 3, 4, 6]
    keys, held = split_frames(100)
    assert len(keys) == 16 and keys[0] == 0 and keys[-1] == 99
    one = split_frames(1)
    assert one[0].tolist() == [0] and one[1].tolist() == []
    for n in range(2, 41):  # at most half the frames shape D; at least one is held out
        keys, held = split_frames(n)
        assert sorted(keys.tolist() + held.tolist()) == list(range(n))
        assert 1 <= len(keys) <= n // 2 and len(held) >= 1


def test_key_and_held_out_silhouettes_match_better_than_the_naked_body():
    f = fit()
    for frames, gain in ((f.keys, 0.05), (f.held, 0.04)):
        before = np.array(ious(f.av, f.masks, frames, refined=False))
        after = np.array(ious(f.out, f.masks, frames, refined=False))
        # measured: keys 0.882 -> 0.954, held out 0.884 -> 0.951 (every frame above 0.93)
        assert after.mean() > before.mean() + gain, (before, after)
        assert (after > before + 0.02).all(), (before, after)
        assert after.min() > 0.92, after


def test_offsets_grow_where_the_clothes_are_and_nowhere_else():
    f = fit()
    n = vertex_normals(f.av.rest_vertices, f.av.faces)
    off = f.out.offsets
    assert off.shape == f.av.rest_vertices.shape and off.dtype == np.float32
    d = (off * n).sum(1)  # D lies along the rest normals: d n
    np.testing.assert_allclose(off, d[:, None] * n, atol=1e-6)
    clothed = f.thickness > 0.02
    # measured: median 25.9 mm where the truth averages 27.7 mm; none of them negative
    assert 0.018 < np.median(d[clothed]) < 0.035
    assert (d[clothed] > 0).mean() > 0.95
    reg = offsets.regions(f.av.rest_vertices, f.av.faces)
    assert not off[reg.face | reg.hands].any()  # no offsets on the face and hands at all
    bare = (f.thickness == 0) & reg.free  # head, arms, calves, feet: no clothes there
    # measured: 2.1 mm mean (smoothness and symmetry carry some of the torso's out)
    assert np.abs(d[bare]).mean() < 0.005, np.abs(d[bare]).mean()
    assert np.abs(d[bare]).mean() < 0.25 * np.median(d[clothed])


def test_the_input_avatar_is_left_as_it_was_and_progress_reaches_one():
    f = fit()
    assert f.out is not f.av
    np.testing.assert_array_equal(f.av.offsets, f.offsets_before)
    np.testing.assert_array_equal(f.av.bone_poses, f.poses_before)
    assert not f.av.offsets.any() and f.out.offsets.any()
    # the polish moved the roots of the returned avatar only
    assert not np.array_equal(f.out.bone_poses, f.av.bone_poses)
    assert f.progress == pytest.approx([(r + 1) / len(f.progress)
                                        for r in range(len(f.progress))])
    assert f.progress[-1] == 1.0


def _polish_until_settled(av: Avatar, t: int, rest: np.ndarray, mask: np.ndarray,
                          calls: int) -> tuple[np.ndarray, np.ndarray]:
    """(first call's shift (3,), the sum of `calls` calls (3,)), moving frame t by each
    answer before the next call, as the consensus rounds do."""
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    total = np.zeros(3)
    first = None
    for _ in range(calls):
        s = polish_translation(av, t, rest, mask, max_px)
        first = s if first is None else first
        total += s
        shift = np.zeros((av.num_frames, 3))
        shift[t] = s
        av = av.with_root_shifts(shift)
    return first, total


@pytest.mark.parametrize("truth", [(0.04, 0.0, -0.03), (-0.03, 0.0, 0.02)])
def test_polish_recovers_a_known_root_shift(truth):
    av = naked(4, start_deg=20.0)
    t = 1
    moved = np.zeros((4, 3))
    moved[t] = truth
    mask = rasterize(av.with_root_shifts(moved).posed(t), av.faces, av.camera).mask
    truth = np.asarray(truth)
    first, total = _polish_until_settled(av, t, av.rest_vertices, mask, calls=10)
    # one call goes the right way but only part of it (measured: a third across the
    # image, x, and a tenth along its height, z; Y is depth): never past the truth
    plane = [0, 2]
    assert (np.sign(first[plane]) == np.sign(truth[plane])).all(), first
    assert (np.abs(first[plane]) < np.abs(truth[plane])).all(), first
    assert np.abs(first[0]) > 0.2 * np.abs(truth[0]), first
    # ten calls settle on the truth across the image (measured: within 4 mm in x and
    # 10 mm in z); depth shows only in the size of the silhouette (measured drift 2.6 cm)
    assert np.abs(total[0] - truth[0]) < 0.006, total
    assert np.abs(total[2] - truth[2]) < 0.015, total
    assert np.abs(total[1]) < 0.05, total


def test_polish_does_not_move_a_frame_that_already_matches():
    av = naked(4, start_deg=20.0)
    max_px = MAX_MATCH_SHARE * max(av.camera.width, av.camera.height)
    mask = rasterize(av.posed(1), av.faces, av.camera).mask
    # no misaligned pixel: fewer than 20 matches, no move at all
    assert not polish_translation(av, 1, av.rest_vertices, mask, max_px).any()
