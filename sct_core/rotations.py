"""SO(3) helpers shared by every caller: quaternions are wxyz (MuJoCo's order), unit norm.

All functions are vectorised over leading dimensions: a quaternion argument is (..., 4), a rotation
vector (..., 3), a matrix (..., 3, 3). Pure numpy.
"""

from __future__ import annotations

import numpy as np

# Below this angle (radians) the exact formulas lose precision and their Taylor series are used.
_SMALL_ANGLE = 1e-8


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s); raises ValueError for a zero or non-finite quaternion."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise ValueError(f"quaternion must have shape (..., 4) wxyz, got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-12):
        raise ValueError("quaternion must be finite and non-zero")
    return q / norm


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """q* = (w, -x, -y, -z); the inverse of a unit quaternion."""
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., :1], -q[..., 1:]], axis=-1)


def quat_multiply(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """Hamilton product q1 ⊗ q2 (rotate by q2 first, then q1)."""
    q1 = np.asarray(q1, dtype=np.float64)
    q2 = np.asarray(q2, dtype=np.float64)
    w1, v1 = q1[..., :1], q1[..., 1:]
    w2, v2 = q2[..., :1], q2[..., 1:]
    w = w1 * w2 - np.sum(v1 * v2, axis=-1, keepdims=True)
    v = w1 * v2 + w2 * v1 + np.cross(v1, v2)
    return np.concatenate([w, v], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (..., 3, 3) of unit quaternion(s) (..., 4) wxyz (normalised first)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) wxyz with w >= 0 of rotation matrix/matrices (..., 3, 3).

    Shepperd's method: pick the largest of (w, x, y, z)² to divide by, so no branch divides by ~0.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation matrix must have shape (..., 3, 3), got {R.shape}")
    m = R.reshape(-1, 3, 3)
    tr = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    choice = np.argmax(diag, axis=1)
    q = np.empty((m.shape[0], 4))
    # 4·q_c² = 1 + 2·diag_c - tr for the chosen component c (diag_0 := tr gives 1 + tr).
    s = 2.0 * np.sqrt(np.maximum(1.0 + 2.0 * diag[np.arange(len(m)), choice] - tr, 1e-300))
    r21, r12 = m[:, 2, 1], m[:, 1, 2]
    r02, r20 = m[:, 0, 2], m[:, 2, 0]
    r10, r01 = m[:, 1, 0], m[:, 0, 1]
    cands = {
        0: (s / 4, (r21 - r12) / s, (r02 - r20) / s, (r10 - r01) / s),
        1: ((r21 - r12) / s, s / 4, (r01 + r10) / s, (r02 + r20) / s),
        2: ((r02 - r20) / s, (r01 + r10) / s, s / 4, (r12 + r21) / s),
        3: ((r10 - r01) / s, (r02 + r20) / s, (r12 + r21) / s, s / 4),
    }
    for c, comps in cands.items():
        sel = choice == c
        q[sel] = np.stack(comps, axis=1)[sel]
    q = np.where(q[:, :1] < 0, -q, q)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(R.shape[:-2] + (4,))


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (..., 3) = angle·axis of unit quaternion(s), angle in [0, π].

    q and -q are the same rotation (double cover): the sign is chosen so that w >= 0, which gives
    the shortest-path rotation vector.
    """
    q = quat_normalize(q)
    q = np.where(q[..., :1] < 0, -q, q)
    w, v = q[..., 0], q[..., 1:]
    n = np.linalg.norm(v, axis=-1)
    # angle = 2·atan2(|v|, w); rotvec = v·angle/|v|, whose limit for |v| -> 0 is v·2/w.
    # (w >= 1 - 1e-16 there, so 2/w is safe; np.maximum keeps the unused branch finite.)
    small = n < _SMALL_ANGLE
    scale = np.where(small, 2.0 / np.maximum(w, 0.5), 2.0 * np.arctan2(n, w) / np.where(small, 1.0, n))
    return v * scale[..., None]


def axis_angle_to_quat(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion (..., 4) wxyz of rotation vector(s) (..., 3) (the exp map)."""
    r = np.asarray(rotvec, dtype=np.float64)
    if r.shape[-1:] != (3,):
        raise ValueError(f"rotation vector must have shape (..., 3), got {r.shape}")
    theta = np.linalg.norm(r, axis=-1)
    safe = np.where(theta < _SMALL_ANGLE, 1.0, theta)
    # sin(θ/2)/θ -> 1/2 - θ²/48 for small θ.
    s = np.where(theta < _SMALL_ANGLE, 0.5 - theta**2 / 48.0, np.sin(theta / 2) / safe)
    return np.concatenate([np.cos(theta / 2)[..., None], r * s[..., None]], axis=-1)


def relative_rotation_vectors(quaternions: np.ndarray) -> np.ndarray:
    """World-frame rotation vectors log(q_{i+1} ⊗ q_i⁻¹), shape (N-1, 3), for a (N, 4) sequence."""
    q = quat_normalize(quaternions)
    return quat_log(quat_multiply(q[1:], quat_conjugate(q[:-1])))


def geodesic_angles(R_prev: np.ndarray, R_next: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3): arccos((tr(R_next R_prevᵀ) - 1) / 2), the argument clipped to
    [-1, 1] so rounding never produces NaN (the summand of paper Eq. 2)."""
    R_prev = np.asarray(R_prev, dtype=np.float64)
    R_next = np.asarray(R_next, dtype=np.float64)
    # tr(A Bᵀ) = Σ_ij A_ij B_ij: no matrix product needed.
    tr = np.sum(R_next * R_prev, axis=(-2, -1))
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))
