"""Several people in one world: one floor for everybody, gaps filled in."""

import numpy as np

from tests.worker.test_texture import synthetic_avatar
from worker.fitting.people import fill_gaps, ground_people, soles


def test_a_person_off_the_floor_slides_along_the_ray_onto_it():
    # the camera (at the origin) 1.2 m above the people's hips, looking at them
    base = synthetic_avatar(frames=4).with_root_shifts(np.tile([0.0, 0.0, -1.2], (4, 1)))
    a = base.with_root_shifts(np.tile([-0.4, 0.0, 0.0], (4, 1)))
    # B as a single camera may see it: 15 % too far along its ray, so its soles sink
    root = base.bone_poses[:, 0, :3, 3] + [0.4, 0.0, 0.0]
    b = base.with_root_shifts(np.tile([0.4, 0.0, 0.0], (4, 1)) + 0.15 * root)
    gap0 = abs(np.median(soles(a)[:, 2]) - np.median(soles(b)[:, 2]))
    (ga, gb), ground = ground_people([a, b])
    gap1 = abs(np.median(soles(ga)[:, 2]) - np.median(soles(gb)[:, 2]))
    assert gap0 > 0.02 and gap1 < 0.3 * gap0, (gap0, gap1)
    assert ground.slide[1] < ground.slide[0]  # B comes nearer, A moves less
    assert np.abs(ground.sole_gap_mm_after).max() < np.abs(ground.sole_gap_mm_before).max()
    # image positions are kept: the root projects where it did
    for t in range(4):
        before, _ = b.camera.project(b.bone_poses[t, :1, :3, 3])
        after, _ = gb.camera.project(gb.bone_poses[t, :1, :3, 3])
        assert np.allclose(before, after, atol=0.5)


def test_gaps_are_interpolated_between_fitted_frames():
    base = synthetic_avatar(frames=8)
    seen = np.array([0, 1, 2, 5, 6, 7])  # hidden in frames 3 and 4
    from dataclasses import replace
    av = replace(base, bone_poses=base.bone_poses[seen], sample_indices=seen,
                 frame_indices=seen * 2, frame_offsets=None)
    full = fill_gaps(av, np.arange(8) * 2, max_gap=2)
    assert list(full.sample_indices) == list(range(8))
    assert list(full.frame_indices) == list(range(0, 16, 2))
    assert np.allclose(full.bone_poses[seen], base.bone_poses[seen])
    mid = full.bone_poses[3:5, 0, :3, 3]  # the root between frames 2 and 5
    lo, hi = base.bone_poses[2, 0, :3, 3], base.bone_poses[5, 0, :3, 3]
    assert np.allclose(mid, [lo + (hi - lo) / 3, lo + 2 * (hi - lo) / 3], atol=1e-6)
    assert fill_gaps(av, np.arange(8) * 2, max_gap=1).num_frames == 6  # too long a gap
