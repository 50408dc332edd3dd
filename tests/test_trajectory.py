"""Trajectory Evaluation (Eq. 1-3) against closed forms and rigid-motion invariance."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sct_core.rotations import axis_angle_to_quat, quat_multiply, quat_to_matrix
from sct_core.trajectory import (
    TrajectoryConfig,
    TrajectoryEvaluator,
    efficiency_score,
    jerk_sums,
    smoothness_score,
    stability_score,
    total_curvature,
    total_rotation,
    total_torsion,
)

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def helix(r, c, turns, n):
    t = np.linspace(0.0, 2 * np.pi * turns, n)
    return np.stack([r * np.cos(t), r * np.sin(t), c * t], axis=1), t[-1]


@pytest.mark.parametrize("r, c", [(0.1, 0.05), (0.2, 0.01), (0.05, 0.2)])
def test_helix_total_curvature_and_torsion(r, c):
    n = 4001
    pts, t_end = helix(r, c, turns=2, n=n)
    length = t_end * np.hypot(r, c)
    kappa, tau = r / (r * r + c * c), c / (r * r + c * c)
    # n-2 turning angles and n-3 binormal angles of the inscribed polyline, each κ·Δs resp. τ·Δs:
    # the sums cover all but one / two of its n-1 segments.
    assert total_curvature(pts) == pytest.approx(kappa * length * (n - 2) / (n - 1), rel=1e-6)
    assert total_torsion(pts) == pytest.approx(tau * length * (n - 3) / (n - 1), rel=1e-5)
    assert total_curvature(pts) == pytest.approx(kappa * length, rel=1e-3)


def test_straight_line_and_standing_gripper_add_nothing():
    line = np.outer(np.linspace(0, 0.3, 50), [1.0, -2.0, 0.5]) + [0.1, 0.2, 0.3]
    assert total_curvature(line) == pytest.approx(0.0, abs=1e-9) and total_torsion(line) == 0.0
    assert efficiency_score(line, a=3.0, b=3.0) == pytest.approx(1.0)
    standing = np.repeat(line[:1], 20, axis=0)
    assert total_curvature(standing) == 0.0 and total_torsion(standing) == 0.0


def test_duplicates_and_sub_eps_jitter_are_merged():
    pts, _ = helix(0.1, 0.05, turns=1, n=200)
    jitter = np.random.default_rng(0).normal(scale=1e-7, size=(600, 3))
    jitter[::3] = 0  # the first copy of each point is the one kept; its two copies merge into it
    repeated = np.repeat(pts, 3, axis=0) + jitter
    assert total_curvature(repeated) == pytest.approx(total_curvature(pts), rel=1e-12)
    assert total_torsion(repeated) == pytest.approx(total_torsion(pts), rel=1e-12)


def test_square_corner_and_planar_circle():
    corner = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], dtype=float)
    assert total_curvature(corner) == pytest.approx(np.pi / 2)
    assert total_torsion(corner) == 0.0  # fewer than 4 points
    t = np.linspace(0, np.pi, 500)
    arc = np.stack([np.cos(t), np.sin(t), np.zeros_like(t)], axis=1)
    # A regular polygon turns by exactly the angle step at each of its 498 interior vertices.
    assert total_curvature(arc) == pytest.approx(498 * np.pi / 499, rel=1e-9)
    assert total_torsion(arc) == pytest.approx(0.0, abs=1e-9)


def test_too_few_points():
    assert total_curvature(np.zeros((2, 3))) == 0.0
    assert total_torsion(np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], float)) == 0.0
    assert smoothness_score(np.zeros((3, 3)), np.tile(IDENTITY, (3, 1)), 0.05, 1.0, 1.0) == 1.0


def test_efficiency_formula():
    pts, _ = helix(0.1, 0.05, turns=1, n=300)
    kc, kt = total_curvature(pts), total_torsion(pts)
    assert efficiency_score(pts, a=0.3, b=0.7) == pytest.approx(1 / (1 + 0.3 * kc + 0.7 * kt))


def test_constant_speed_rotation_stability():
    axis = np.array([1.0, 2.0, -1.0]) / np.sqrt(6)
    angles = np.linspace(0, 2.5, 26)  # 0.1 rad per step, total 2.5 rad
    R = quat_to_matrix(axis_angle_to_quat(angles[:, None] * axis))
    assert total_rotation(R) == pytest.approx(2.5, rel=1e-9)
    assert stability_score(R, k=0.4) == pytest.approx(np.exp(-0.4 * 2.5), rel=1e-9)


def test_cubic_position_has_jerk_exactly_6c():
    c, dt, n = np.array([0.3, -0.2, 0.5]), 0.05, 30
    t = np.arange(n) * dt
    p = c * t[:, None] ** 3 + [0.1, 0.0, 0.4]
    trans, rot = jerk_sums(p, np.tile(IDENTITY, (n, 1)), dt)
    assert trans == pytest.approx((n - 3) * np.sum((6 * c) ** 2) * dt, rel=1e-6)
    assert rot == 0.0
    assert smoothness_score(p, np.tile(IDENTITY, (n, 1)), dt, mu=0.01, w_rot=2.0) == pytest.approx(
        np.exp(-0.01 * trans), rel=1e-12
    )


def test_cubic_angle_has_angular_jerk_exactly_6c_under_sign_flips():
    c, dt, n = 0.8, 0.05, 25
    axis = np.array([0.0, 0.6, 0.8])
    theta = c * (np.arange(n) * dt) ** 3
    q = axis_angle_to_quat(theta[:, None] * axis)
    q *= np.where(np.arange(n) % 3 == 0, -1.0, 1.0)[:, None]  # the double cover must not matter
    trans, rot = jerk_sums(np.zeros((n, 3)), q, dt)
    assert trans == 0.0
    assert rot == pytest.approx((n - 3) * (6 * c) ** 2 * dt, rel=1e-6)


def test_quality_is_weighted_mean():
    pts, _ = helix(0.1, 0.05, turns=0.5, n=24)
    q = axis_angle_to_quat(np.linspace(0, 0.5, 24)[:, None] * [0, 0, 1.0])
    base = dict(a=0.2, b=0.1, k=0.5, mu=1e-4, w_rot=0.1)
    s = TrajectoryEvaluator(TrajectoryConfig(**base)).evaluate(pts, q, 0.05)
    assert s.quality == pytest.approx((s.efficiency + s.stability + s.smoothness) / 3)
    only_eff = TrajectoryEvaluator(TrajectoryConfig(**base, weights=(1, 0, 0))).evaluate(pts, q, 0.05)
    assert only_eff.quality == pytest.approx(s.efficiency)
    w = TrajectoryEvaluator(TrajectoryConfig(**base, weights=(1, 2, 3))).evaluate(pts, q, 0.05)
    assert w.quality == pytest.approx((s.efficiency + 2 * s.stability + 3 * s.smoothness) / 6)
    assert s.efficiency == pytest.approx(efficiency_score(pts, 0.2, 0.1))
    assert s.stability == pytest.approx(stability_score(quat_to_matrix(q), 0.5))
    assert s.smoothness == pytest.approx(smoothness_score(pts, q, 0.05, 1e-4, 0.1))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(a=-1.0), "TrajectoryConfig.a"),
        (dict(k=float("nan")), "TrajectoryConfig.k"),
        (dict(mu="x"), "TrajectoryConfig.mu"),
        (dict(eps=0.0), "TrajectoryConfig.eps"),
        (dict(weights=(1, 1)), "TrajectoryConfig.weights"),
        (dict(weights=(1, -1, 1)), r"TrajectoryConfig.weights\[1\]"),
        (dict(weights=(0, 0, 0)), "TrajectoryConfig.weights"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TrajectoryConfig(**kwargs)


def test_evaluate_rejects_bad_shapes():
    ev = TrajectoryEvaluator()
    with pytest.raises(ValueError, match=r"positions must have shape \(N, 3\), got \(5, 2\)"):
        ev.evaluate(np.zeros((5, 2)), np.tile(IDENTITY, (5, 1)), 0.05)
    with pytest.raises(ValueError, match=r"quaternions must have shape \(5, 4\)"):
        ev.evaluate(np.zeros((5, 3)), np.tile(IDENTITY, (4, 1)), 0.05)
    with pytest.raises(ValueError, match="dt must be > 0"):
        ev.evaluate(np.zeros((5, 3)), np.tile(IDENTITY, (5, 1)), 0.0)
    with pytest.raises(ValueError, match="positions must be finite"):
        ev.evaluate(np.full((5, 3), np.nan), np.tile(IDENTITY, (5, 1)), 0.05)


# --- invariants ---------------------------------------------------------------------------------

# Positions on a 1 cm grid: distances and binormal cross products then never sit at the eps
# threshold, where an arbitrarily small rounding change legitimately flips merge/undefined decisions.
coords = st.integers(-50, 50).map(lambda i: i * 0.01)
windows = st.integers(1, 30).flatmap(
    lambda n: st.tuples(
        arrays(np.float64, (n, 3), elements=coords),
        arrays(np.float64, (n, 3), elements=st.floats(-1.5, 1.5, allow_nan=False, width=64)),
    )
)
configs = st.builds(
    TrajectoryConfig,
    a=st.floats(0, 5),
    b=st.floats(0, 5),
    k=st.floats(0, 5),
    mu=st.floats(0, 1e-2),
    w_rot=st.floats(0, 1),
)


@given(windows, configs, st.floats(0.01, 0.2))
def test_scores_in_unit_interval(window, config, dt):
    pos, rotvecs = window
    s = TrajectoryEvaluator(config).evaluate(pos, axis_angle_to_quat(rotvecs), dt)
    for v in (s.efficiency, s.stability, s.smoothness, s.quality):
        assert 0.0 <= v <= 1.0


@given(
    windows,
    arrays(np.float64, 3, elements=st.floats(-2, 2, allow_nan=False, width=64)),
    arrays(np.float64, 3, elements=coords),
)
def test_scores_invariant_to_rigid_motion(window, g_rotvec, shift):
    pos, rotvecs = window
    q = axis_angle_to_quat(rotvecs)
    g = axis_angle_to_quat(g_rotvec)
    moved_pos = pos @ quat_to_matrix(g).T + shift
    moved_q = quat_multiply(np.broadcast_to(g, q.shape), q)
    ev = TrajectoryEvaluator(TrajectoryConfig(a=0.5, b=0.5, k=0.5, mu=1e-3, w_rot=0.1))
    a = ev.integrals(pos, q, 0.05)
    b = ev.integrals(moved_pos, moved_q, 0.05)
    for name in ("total_curvature", "total_torsion", "total_rotation", "translational_jerk", "angular_jerk"):
        assert getattr(b, name) == pytest.approx(getattr(a, name), rel=1e-6, abs=1e-6), name


def test_planar_inflections_flip_the_binormal():
    # Left turn, then right turn, then left turn, all in the z = 0 plane: binormals +z, -z, +z.
    zigzag = np.array([[0, 0, 0], [1, 0, 0], [2, 1, 0], [3, 1, 0], [4, 2, 0]], dtype=float)
    assert total_torsion(zigzag) == pytest.approx(2 * np.pi)
    assert total_curvature(zigzag) == pytest.approx(3 * np.pi / 4)  # three 45° turns
