"""Motion over time: joint acceleration over unevenly spaced samples, and jitter."""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar


def acceleration(joints, times_s):
    """Second derivative of joint positions over unevenly spaced samples.

    joints: (T, J, 3) metres (numpy or torch); times_s: (T,) seconds, increasing.
    Returns (T - 2, J, 3) m/s^2 (empty when T < 3)."""
    t = times_s
    dt = t[1:] - t[:-1]
    v = (joints[1:] - joints[:-1]) / dt[:, None, None]
    return 2 * (v[1:] - v[:-1]) / (t[2:] - t[:-2])[:, None, None]


def jitter_mm(avatar: Avatar, times_s: np.ndarray, fps: float) -> float:
    """Mean joint speed change between frames at the video's own rate (mm/frame):
    |J(t+1) - 2J(t) + J(t-1)| with the acceleration of the used (possibly sparse)
    samples scaled to one source frame step. times_s: (T,) seconds of the used frames."""
    j = avatar.bone_poses[:, :, :3, 3]
    if len(j) < 3:
        return 0.0
    a = np.linalg.norm(acceleration(j, np.asarray(times_s, np.float64)), axis=-1)
    return float(a.mean() / fps**2 * 1000)
