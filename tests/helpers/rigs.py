"""Camera rigs with known geometry for the multi-view tests."""

from __future__ import annotations

import numpy as np

from worker.render.camera import Camera, look_at_camera


def ring(n: int = 4, radius: float = 3.0) -> dict[str, Camera]:
    """n 640 x 480 look-at cameras named cam00.. on a circle of `radius` metres around the
    point (0, 0, 1), at heights 1.2 and 1.5 m in turn (anny world, Z up)."""
    cams = {}
    for i in range(n):
        a = 2 * np.pi * i / n
        eye = np.array([radius * np.cos(a), radius * np.sin(a), 1.2 + 0.3 * (i % 2)])
        cams[f"cam{i:02d}"] = look_at_camera(eye, np.array([0, 0, 1.0]), 640, 480, 45.0)
    return cams
