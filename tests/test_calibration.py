"""Calibration of the trajectory coefficients: the fit on synthetic windows, then a real rollout."""

import math
import re

import numpy as np
import pytest

from sct_core.calibration import (
    CalibrationArgs,
    balanced_accuracy,
    choose_target,
    fit_coefficients,
    main,
    qualities,
    rollout_window,
)
from sct_core.trajectory import TrajectoryConfig, TrajectoryEvaluator, TrajectoryIntegrals


def _raws(scale, n=21, seed=0, **fixed):
    """Windows whose raw sums are scale * base * lognormal noise (median = scale * base)."""
    rng = np.random.default_rng(seed)
    base = dict(
        total_curvature=2.0, total_torsion=5.0, total_rotation=0.2, translational_jerk=1e4, angular_jerk=5e4
    )
    base.update(fixed)
    noise = np.exp(rng.normal(scale=0.2, size=(n, len(base))))
    noise /= np.median(noise, axis=0)  # exact medians
    return [
        TrajectoryIntegrals(**{k: scale * v * z for (k, v), z in zip(base.items(), row, strict=True)})
        for row in noise
    ]


def _median_window(raws):
    return TrajectoryIntegrals(
        **{
            f: float(np.median([getattr(r, f) for r in raws]))
            for f in TrajectoryIntegrals.__dataclass_fields__
        }
    )


def test_median_expert_window_scores_the_target_on_each_score():
    expert, degraded = _raws(1.0), _raws(3.0, seed=1)
    cfg = fit_coefficients(expert, degraded, target=0.9)
    s = TrajectoryEvaluator(cfg).score(_median_window(expert))
    assert s.efficiency == pytest.approx(0.9) and s.stability == pytest.approx(0.9)
    assert s.smoothness == pytest.approx(0.9) and s.quality == pytest.approx(0.9)
    med = _median_window(expert)
    # w_rot makes both jerk terms weigh the same on the median expert window.
    assert cfg.w_rot * med.angular_jerk == pytest.approx(med.translational_jerk)
    # Curvature and torsion separate equally (both x3): the efficiency budget is split evenly.
    assert cfg.a * med.total_curvature == pytest.approx(cfg.b * med.total_torsion)


def test_a_sum_that_does_not_separate_gets_no_weight():
    expert = _raws(1.0)
    degraded = [
        TrajectoryIntegrals(**{**r.__dict__, "total_torsion": e.total_torsion})
        for r, e in zip(_raws(3.0, seed=1), expert, strict=True)
    ]
    cfg = fit_coefficients(expert, degraded, target=0.9)
    assert cfg.b == 0.0 and cfg.a > 0


def test_zero_expert_median_gives_a_zero_coefficient():
    expert = _raws(1.0, total_rotation=0.0)
    cfg = fit_coefficients(expert, _raws(2.0, seed=1), target=0.9)
    assert cfg.k == 0.0
    with pytest.raises(ValueError, match="target must be in"):
        fit_coefficients(expert, expert, target=1.0)
    with pytest.raises(ValueError, match="need at least one window"):
        fit_coefficients([], expert, target=0.9)


def test_balanced_accuracy():
    assert balanced_accuracy(np.array([0.9, 0.8]), np.array([0.1, 0.2]), 0.75) == 1.0
    assert balanced_accuracy(np.array([0.9, 0.7]), np.array([0.8, 0.2]), 0.75) == 0.5


def test_choose_target_separates_and_respects_the_margin():
    expert, degraded = _raws(1.0), _raws(4.0, seed=1)
    target, cfg = choose_target(expert, degraded, threshold=0.75, margin=0.1)
    qe, qd = qualities(cfg, expert), qualities(cfg, degraded)
    assert np.median(qe) >= 0.85
    assert balanced_accuracy(qe, qd, 0.75) == 1.0
    assert cfg == fit_coefficients(expert, degraded, target)
    with pytest.raises(ValueError, match="no target"):
        choose_target(expert, degraded, threshold=0.75, margin=0.25)


def test_args_validation():
    with pytest.raises(ValueError, match="window must be >= 4"):
        CalibrationArgs(window=3)
    with pytest.raises(ValueError, match="init_states"):
        CalibrationArgs(init_states=0)
    with pytest.raises(ValueError, match="threshold"):
        CalibrationArgs(threshold=2.0)
    with pytest.raises(ValueError, match="first_state"):
        CalibrationArgs(first_state=-1)


def test_first_state_selects_disjoint_initial_states():
    from sct_core.calibration import check_against_benchmark, collect

    samples = collect(CalibrationArgs(suites=("spatial",), tasks_per_suite=1, init_states=2, first_state=48))
    assert sorted({s.init_state for s in samples}) == [48, 49]
    with pytest.raises(ValueError, match="at most 50"):
        check_against_benchmark(CalibrationArgs(suites=("spatial",), init_states=2, first_state=49))


# --- on the embedded benchmark ------------------------------------------------------------------


def test_rollout_window_on_the_embedded_env():
    from sct_core.envs.tabletop import TabletopEnv
    from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig

    env = TabletopEnv("spatial", image_size=32, cameras=("agentview",))
    try:
        task = env.tasks()[0]
        policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
        pos, quat = rollout_window(env, policy, task, 0, 0, 24)
        again = rollout_window(env, policy, task, 0, 0, 24)
        assert pos.shape == (24, 3) and quat.shape == (24, 4)
        np.testing.assert_array_equal(pos, again[0])  # deterministic
        assert np.linalg.norm(pos[-1] - pos[0]) > 0.01  # the expert actually moved
        # The calibrated defaults score the clean expert well above the paper's threshold.
        assert TrajectoryEvaluator().evaluate(pos, quat, env.action_spec.control_dt).quality > 0.75
    finally:
        env.close()


def test_calibrate_command_end_to_end(capsys):
    assert (
        main(["--suites", "spatial", "--tasks-per-suite", "1", "--init-states", "2"], "vla-sct calibrate")
        == 0
    )
    out = capsys.readouterr().out
    assert "| total_curvature |" in out and "| **quality** |" in out
    line = [ln for ln in out.splitlines() if ln.startswith("TrajectoryConfig(")][0]
    values = dict(re.findall(r"(\w+)=([-+.\deE]+)", line))
    assert set(values) == {"a", "b", "k", "mu", "w_rot"}
    cfg = TrajectoryConfig(**{k: float(v) for k, v in values.items()})  # a valid config
    assert all(math.isfinite(v) for v in (cfg.a, cfg.b, cfg.k, cfg.mu, cfg.w_rot))
