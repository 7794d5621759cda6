"""Motion over time: keyframes and what lies between them, joint acceleration over unevenly
spaced samples, and jitter."""

from __future__ import annotations

import numpy as np

from worker.body.avatar import Avatar


def keyframe_indices(T: int, k: int) -> np.ndarray:
    """k (or T, when fewer) evenly spread frame indices of T, the first and last included."""
    return np.unique(np.linspace(0, T - 1, min(T, k)).round().astype(np.int64))


def between(keys: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where each of T frames lies among keyframes at frame indices keys (K,) ascending:
    (lo (T,), hi (T,) positions in keys of the keyframes before and after it; a (T,) its
    share of the way from lo to hi, 0 before the first keyframe and 1 after the last, so
    that a blend is held beyond the ends)."""
    t = np.arange(T)
    if len(keys) < 2:
        z = np.zeros(T, np.int64)
        return z, z, np.zeros(T)
    hi = np.clip(np.searchsorted(keys, t), 1, len(keys) - 1)
    lo = hi - 1
    return lo, hi, np.clip((t - keys[lo]) / (keys[hi] - keys[lo]), 0, 1)


def interpolate_frames(values: np.ndarray, keys: np.ndarray, T: int) -> np.ndarray:
    """values (K, ...) at frame indices keys (K,) ascending, linearly interpolated to all
    T frames (held beyond the ends): (T, ...)."""
    lo, hi, a = between(keys, T)
    a = a.reshape(-1, *([1] * (values.ndim - 1)))
    return values[lo] * (1 - a) + values[hi] * a


def interpolate_rotvecs(rotvecs, keys: np.ndarray, T: int) -> np.ndarray:
    """Rotation vectors (K, ..., 3) (numpy or torch; computed in their dtype) at frame
    indices keys (K,) ascending, blended to all T frames as normalised quaternion blends
    on the shorter arc (nlerp) between the keyframes around each, held beyond the ends:
    (T, ..., 3) numpy. A linear blend of rotation vectors would take the long way round
    where a body turning on the spot crosses half a turn. Used by the multi-view fit's
    keyframes and the monocular fit's warm start."""
    import roma
    import torch

    lo, hi, a = between(keys, T)
    r = torch.as_tensor(rotvecs).detach()
    q = roma.rotvec_to_unitquat(r)
    lo_t, hi_t = torch.as_tensor(lo), torch.as_tensor(hi)
    q0, q1 = q[lo_t], q[hi_t]
    q1 = torch.where(((q0 * q1).sum(-1, keepdim=True) < 0), -q1, q1)
    w = torch.as_tensor(a, dtype=r.dtype).reshape(-1, *([1] * (q0.dim() - 1)))
    qi = torch.nn.functional.normalize(q0 * (1 - w) + q1 * w, dim=-1)
    return roma.unitquat_to_rotvec(qi).numpy()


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
