"""Rotation helpers (axis-angle <-> matrix, quaternion wxyz) used by the robot and the policy."""

from __future__ import annotations

import numpy as np


def rotvec_to_mat(v: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: R = I + sin(t) K + (1 - cos(t)) K^2 for the axis-angle vector v."""
    t = float(np.linalg.norm(v))
    if t < 1e-12:
        return np.eye(3)
    k = np.asarray(v, dtype=np.float64) / t
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(t) * kx + (1.0 - np.cos(t)) * (kx @ kx)


def mat_to_rotvec(r: np.ndarray) -> np.ndarray:
    """Log map of SO(3): the axis-angle vector of the rotation matrix r (angle in [0, pi])."""
    cos_t = np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0)
    t = float(np.arccos(cos_t))
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    if t < 1e-7:
        return w / 2.0
    if np.pi - t < 1e-4:
        # Near pi the skew part vanishes: take the axis from the symmetric part.
        axis = np.sqrt(np.clip((np.diag(r) + 1.0) / 2.0, 0.0, None))
        i = int(np.argmax(axis))
        axis = np.sign(np.where(np.arange(3) == i, 1.0, r[i] + r[:, i])) * axis
        return t * axis / np.linalg.norm(axis)
    return t * w / (2.0 * np.sin(t))


def mat_to_quat(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion wxyz with w >= 0."""
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(r, dtype=np.float64).reshape(9))
    return q if q[0] >= 0 else -q


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2.0), 0.0, 0.0, np.sin(yaw / 2.0)])
