"""How far round the person the views go, from the fitted root yaw."""

from __future__ import annotations

import numpy as np
import pytest

from tests.helpers.avatars import anny_avatar, turning_poses
from worker.fitting.coverage import coverage_deg, root_yaw_deg


def test_coverage_is_the_circle_less_the_widest_gap():
    assert coverage_deg(np.arange(8) * 45.0) == 315.0
    assert coverage_deg([350.0, 10.0, 30.0]) == 40.0
    assert coverage_deg([0.0]) == 0.0


def test_the_root_yaw_of_a_body_turning_in_eight_steps():
    av = anny_avatar(turning_poses(8, start_deg=10.0), None, fps=1.0)
    yaw = root_yaw_deg(av)
    steps = np.diff(np.unwrap(np.radians(yaw)))
    assert np.degrees(np.abs(steps)) == pytest.approx(np.full(7, 45.0), abs=0.5)
    assert coverage_deg(yaw) == pytest.approx(315.0, abs=0.5)
    assert coverage_deg(yaw[:3]) == pytest.approx(90.0, abs=0.5)  # photos from one side
