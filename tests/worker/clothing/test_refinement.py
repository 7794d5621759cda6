"""The frame refinement on a synthetic clip with a known answer: an anny body turning in
front of a fixed camera already wears its true consensus shape D (3 cm on the torso, 2.5 cm
on the thighs); in frames 1 and 3 its masks show 2 cm more on the torso (a coat that swings
out), in frames 0 and 2 they match D exactly."""

from __future__ import annotations

import functools
from dataclasses import replace

import numpy as np

from tests.helpers.avatars import (
    anny_avatar,
    normal_offsets,
    part_thickness,
    silhouettes,
    turning_poses,
)
from worker.body.avatar import Avatar
from worker.clothing.consensus import ious
from worker.clothing.refinement import BOUNDS, refine
from worker.render.camera import look_at_camera
from worker.render.raster import vertex_normals

BULGED = [1, 3]
STILL = [0, 2]


@functools.lru_cache(maxsize=1)
def case() -> tuple[Avatar, np.ndarray, np.ndarray, np.ndarray, list[float]]:
    """(avatar wearing the true D, masks (4, H, W), bulge (V,) metres, refined offsets
    (4, V, 3), progress reported)."""
    cam = look_at_camera([0.0, -3.0, 0.1], [0.0, 0.0, 0.0], 160, 224, fov_y_deg=45.0)
    av = anny_avatar(turning_poses(4, start_deg=20.0), cam, fps=10.0)
    av = replace(av, offsets=normal_offsets(av, part_thickness(
        av, {"torso": 0.03, "upperleg": 0.025})))
    bulge = part_thickness(av, {"torso": 0.02})
    extra = np.zeros((4, *av.offsets.shape), np.float32)
    extra[BULGED] = normal_offsets(av, bulge)
    masks = silhouettes(replace(av, frame_offsets=extra))
    seen: list[float] = []
    return av, masks, bulge, refine(av, masks, progress=seen.append), seen


def test_refinement_follows_each_frames_own_silhouette():
    av, masks, bulge, out, _ = case()
    frames = np.arange(4)
    before = np.array(ious(av, masks, frames, refined=False))
    after = np.array(ious(replace(av, frame_offsets=out), masks, frames, refined=True))
    # measured: bulged frames 0.955 -> 0.985; the others match D exactly before and after
    assert (after[BULGED] > before[BULGED] + 0.02).all(), (before, after)
    assert (after[BULGED] > 0.975).all(), after
    assert (after[STILL] >= before[STILL] - 0.002).all(), (before, after)


def test_refinement_offsets_push_out_where_the_bulge_is_and_stay_bounded():
    av, masks, bulge, out, seen = case()
    assert out.shape == (4, *av.rest_vertices.shape) and out.dtype == np.float32
    n = vertex_normals(av.clothed_rest, av.faces)
    d = (out * n[None]).sum(2)  # along the clothed rest normals
    np.testing.assert_allclose(out, d[..., None] * n[None], atol=1e-6)
    assert (d >= BOUNDS[0] - 1e-6).all() and (d <= BOUNDS[1] + 1e-6).all()
    swollen = bulge > 0.015
    for t in BULGED:
        # measured 4.2-4.4 mm: only the bulge's silhouette edge is seen, the smoothness and
        # the L2 pull keep the rest of it near D
        assert d[t, swollen].mean() > 0.002, d[t, swollen].mean()
        assert np.abs(d[t, bulge == 0]).mean() < 0.25 * d[t, swollen].mean()
    assert np.abs(d[STILL]).max() < 1e-3  # nothing to follow: no offsets
    assert seen == [0.25, 0.5, 0.75, 1.0]


def test_refinement_leaves_its_input_alone():
    av, masks, *_ = case()
    assert av.frame_offsets is None  # refine returns offsets; the avatar is not touched
    np.testing.assert_array_equal(av.offsets, normal_offsets(av, part_thickness(
        av, {"torso": 0.03, "upperleg": 0.025})))


def test_refinement_in_two_processes_gives_the_same_offsets():
    av, masks, _, out, _ = case()
    seen: list[float] = []
    np.testing.assert_array_equal(refine(av, masks, progress=seen.append, workers=2), out)
    assert seen == [0.25, 0.5, 0.75, 1.0]
