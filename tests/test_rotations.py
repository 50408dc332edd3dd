"""SO(3) helpers against MuJoCo's own quaternion routines and algebraic laws."""

import mujoco
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sct_core.rotations import (
    axis_angle_to_quat,
    geodesic_angles,
    matrix_to_quat,
    quat_conjugate,
    quat_log,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
    relative_rotation_vectors,
)

finite = st.floats(-1.0, 1.0, allow_nan=False, width=64)
quats = arrays(np.float64, 4, elements=finite).filter(lambda q: np.linalg.norm(q) > 1e-3)
# Rotation vectors strictly inside the ball of radius π, where log is the inverse of exp.
rotvecs = arrays(np.float64, 3, elements=st.floats(-1.8, 1.8, allow_nan=False, width=64))


def _same_rotation(q1, q2, atol=1e-9):
    return np.allclose(q1, q2, atol=atol) or np.allclose(q1, -q2, atol=atol)


@given(quats)
def test_quat_to_matrix_matches_mujoco(q):
    q = quat_normalize(q)
    ref = np.zeros(9)
    mujoco.mju_quat2Mat(ref, q)
    np.testing.assert_allclose(quat_to_matrix(q), ref.reshape(3, 3), atol=1e-12)


@given(quats, quats)
def test_quat_multiply_matches_mujoco_and_matrices(q1, q2):
    q1, q2 = quat_normalize(q1), quat_normalize(q2)
    ref = np.zeros(4)
    mujoco.mju_mulQuat(ref, q1, q2)
    prod = quat_multiply(q1, q2)
    np.testing.assert_allclose(prod, ref, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(prod), quat_to_matrix(q1) @ quat_to_matrix(q2), atol=1e-12)


@given(quats)
def test_conjugate_is_inverse(q):
    q = quat_normalize(q)
    np.testing.assert_allclose(quat_multiply(q, quat_conjugate(q)), [1, 0, 0, 0], atol=1e-12)


@given(quats)
def test_matrix_to_quat_round_trip(q):
    q = quat_normalize(q)
    back = matrix_to_quat(quat_to_matrix(q))
    assert back[0] >= 0
    assert _same_rotation(back, q)


def test_matrix_to_quat_near_half_turns():
    # w ~ 0: the branch that divides by x, y or z is taken.
    for axis in np.eye(3):
        q = axis_angle_to_quat(axis * (np.pi - 1e-9))
        assert _same_rotation(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-8)


@given(rotvecs)
def test_exp_log_inverse_and_matches_mujoco(r):
    q = axis_angle_to_quat(r)
    ref = np.zeros(4)
    angle = np.linalg.norm(r)
    if angle > 0:
        mujoco.mju_axisAngle2Quat(ref, r / angle, angle)
        np.testing.assert_allclose(q, ref, atol=1e-12)
    np.testing.assert_allclose(quat_log(q), r, atol=1e-9)


@given(quats)
def test_log_handles_double_cover(q):
    r, r_neg = quat_log(q), quat_log(-np.asarray(q))
    if np.linalg.norm(r) < np.pi - 1e-6:  # at exactly π, r and -r are the same rotation
        np.testing.assert_allclose(r_neg, r, atol=1e-12)
    assert _same_rotation(axis_angle_to_quat(r_neg), axis_angle_to_quat(r))
    assert np.linalg.norm(r) <= np.pi + 1e-12
    assert _same_rotation(axis_angle_to_quat(r), quat_normalize(q))


def test_log_small_angles_are_accurate():
    for angle in (1e-12, 1e-9, 1e-7, 1e-4):
        r = np.array([0.0, angle, 0.0])
        np.testing.assert_allclose(quat_log(axis_angle_to_quat(r)), r, rtol=1e-9, atol=0)


@given(rotvecs)
def test_geodesic_angle_is_rotation_angle(r):
    R = quat_to_matrix(axis_angle_to_quat(r))
    assert geodesic_angles(np.eye(3), R) == pytest.approx(np.linalg.norm(r), abs=1e-7)


def test_geodesic_angle_clips_rounding():
    # A trace slightly above 3 from rounding must give 0, not NaN.
    R = np.eye(3) * (1 + 1e-15)
    assert geodesic_angles(np.eye(3), R) == 0.0


def test_relative_rotation_vectors_ignore_sign_flips():
    rng = np.random.default_rng(0)
    steps = rng.normal(scale=0.3, size=(10, 3))
    q = [np.array([1.0, 0, 0, 0])]
    for s in steps:
        q.append(quat_multiply(axis_angle_to_quat(s), q[-1]))
    q = np.array(q)
    flipped = q * rng.choice([-1.0, 1.0], size=(len(q), 1))
    np.testing.assert_allclose(relative_rotation_vectors(flipped), steps, atol=1e-12)


@pytest.mark.parametrize("bad", [np.zeros(4), np.array([np.nan, 0, 0, 1]), np.zeros(3)])
def test_bad_quaternions_raise(bad):
    with pytest.raises(ValueError, match="quaternion"):
        quat_normalize(bad)
