"""Grasp Perturbation (Eq. 4-7): LWME against independent references, Eq. 7's noise statistics."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.special import softmax

from sct_core.memory import ExperienceMemory
from sct_core.perturbation import (
    REASON_EMPTY,
    REASON_FLOOR,
    GraspPerturber,
    LWMEResult,
    PerturbationConfig,
    lwme,
    perturb,
    rbf_log_weights,
)
from sct_core.records import LWMEDiagnostics


def _memory(seed=0, m=40, f=6, d=7):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(m, f)), rng.normal(size=(m, d)), rng.normal(size=f)


def test_lwme_matches_numpy_weighted_moments():
    feats, acts, q = _memory()
    gamma = 0.3
    w = np.exp(-gamma * np.sum((feats - q) ** 2, axis=1))  # Eq. 4 written out
    res = lwme(feats, acts, q, gamma)
    assert res.supported and res.reason == ""
    np.testing.assert_allclose(res.weights, w / w.sum(), rtol=1e-12)
    np.testing.assert_allclose(res.mean, np.average(acts, axis=0, weights=w), rtol=1e-12)
    np.testing.assert_allclose(res.cov, np.cov(acts.T, aweights=w, bias=True), rtol=1e-10, atol=1e-14)
    assert res.n_eff == pytest.approx(w.sum() ** 2 / np.sum(w**2))
    assert res.max_raw_weight == pytest.approx(w.max())


def test_lwme_is_stable_when_every_raw_weight_underflows():
    feats, acts, q = _memory()
    far = feats * 100.0 + 50.0  # ||v_c - v_i||² ~ 1e5: exp(-γ d²) is 0.0 in float64
    gamma = 0.3
    d2 = np.sum((far - q) ** 2, axis=1)
    assert np.all(np.exp(-gamma * d2) == 0.0)
    res = lwme(far, acts, q, gamma)
    assert res.supported and res.max_raw_weight == 0.0
    w = softmax(-gamma * d2)  # independent log-space reference
    np.testing.assert_allclose(res.weights, w, rtol=1e-9, atol=1e-300)
    np.testing.assert_allclose(res.mean, w @ acts, rtol=1e-9)
    assert np.all(np.isfinite(res.cov)) and res.n_eff >= 1.0
    # ...unless a floor asks for at least some raw support.
    floored = lwme(far, acts, q, gamma, weight_floor=1e-9)
    assert not floored.supported and floored.reason == REASON_FLOOR and floored.mean is None


def test_n_eff_extremes():
    acts = np.random.default_rng(1).normal(size=(10, 7))
    same = lwme(np.zeros((10, 3)), acts, np.ones(3), gamma=2.0)
    assert same.n_eff == pytest.approx(10.0)
    np.testing.assert_allclose(same.mean, acts.mean(axis=0))
    feats = np.zeros((10, 3))
    feats[1:] = 10.0
    one = lwme(feats, acts, np.zeros(3), gamma=1.0)
    assert one.n_eff == pytest.approx(1.0)
    np.testing.assert_allclose(one.mean, acts[0])
    np.testing.assert_allclose(one.cov, 0.0, atol=1e-12)


def test_empty_memory_is_a_result():
    res = lwme(np.zeros((0, 0)), np.zeros((0, 0)), np.ones(4), gamma=1.0)
    assert not res.supported and res.reason == REASON_EMPTY
    assert res.mean is None and res.cov is None and res.n_eff == 0.0 and res.max_raw_weight == 0.0


def test_lwme_rejects_bad_shapes():
    feats, acts, q = _memory()
    with pytest.raises(ValueError, match=r"features must have shape \(40, 6\)"):
        lwme(feats[:, :5], acts, q, 1.0)
    with pytest.raises(ValueError, match="query must have shape"):
        lwme(feats, acts, q[None], 1.0)
    with pytest.raises(ValueError, match="gamma must be >= 0"):
        lwme(feats, acts, q, -1.0)


small = st.floats(-3, 3, allow_nan=False, width=64)


def memories(max_m: int, f: int, d: int, feature_elements, action_elements=small):
    """(features (M, f), actions (M, d)) with 1 <= M <= max_m."""
    return st.integers(1, max_m).flatmap(
        lambda m: st.tuples(
            arrays(np.float64, (m, f), elements=feature_elements),
            arrays(np.float64, (m, d), elements=action_elements),
        )
    )


@given(
    memories(12, 3, 4, small),
    arrays(np.float64, 3, elements=small),
    st.floats(0, 20),
)
def test_lwme_invariants(mem, query, gamma):
    feats, acts = mem
    res = lwme(feats, acts, query, gamma)
    assert res.weights.sum() == pytest.approx(1.0)
    assert 1.0 - 1e-9 <= res.n_eff <= len(acts) + 1e-9
    assert np.all(res.mean >= acts.min(axis=0) - 1e-9) and np.all(res.mean <= acts.max(axis=0) + 1e-9)
    np.testing.assert_allclose(res.cov, res.cov.T)
    assert np.linalg.eigvalsh(res.cov).min() >= -1e-9


def test_perturbation_noise_has_the_stated_covariance():
    rng = np.random.default_rng(7)
    a = rng.normal(size=(7, 7))
    Q = a @ a.T / 7
    mu = rng.normal(size=7)
    res = LWMEResult(mu, Q, np.ones(1), 1.0, 1.0, True)
    a_c = rng.normal(size=7)
    alpha, beta, T, sigma, lam = 0.4, 0.5, 2.0, 0.3, 0.1
    big = np.full(7, 1e6)
    draws = np.array([perturb(a_c, res, alpha, beta, T, sigma, lam, -big, big, rng) for _ in range(20_000)])
    expected_cov = T * beta * (Q + lam * np.eye(7)) + sigma**2 * np.eye(7)
    scale = np.sqrt(np.outer(np.diag(expected_cov), np.diag(expected_cov)))
    # Sample covariance of 20k draws: standard error ~ scale·sqrt(2/20000) = 0.01·scale.
    np.testing.assert_array_less(np.abs(np.cov(draws.T) - expected_cov), 0.05 * scale)
    se = np.sqrt(np.diag(expected_cov) / len(draws))
    np.testing.assert_array_less(np.abs(draws.mean(axis=0) - (a_c + alpha * (mu - a_c))), 5 * se)


def test_perturb_with_singular_cov_and_no_noise_is_the_pull():
    res = lwme(np.zeros((1, 2)), np.array([[1.0, -1.0, 0.5]]), np.zeros(2), gamma=1.0)  # Q = 0
    out = perturb(
        np.zeros(3), res, 0.25, 1.0, 1.0, 0.0, 0.0, -np.ones(3), np.ones(3), np.random.default_rng(0)
    )
    np.testing.assert_allclose(out, [0.25, -0.25, 0.125], atol=1e-12)


def test_no_support_returns_a_c_unchanged():
    res = lwme(np.zeros((0, 0)), np.zeros((0, 0)), np.ones(2), gamma=1.0)
    a_c = np.array([2.0, -3.0, 0.1])  # even outside the bounds: nothing was applied
    out = perturb(a_c, res, 0.5, 1, 1, 0.1, 1e-6, -np.ones(3), np.ones(3), np.random.default_rng(0))
    np.testing.assert_array_equal(out, a_c)
    assert out is not a_c


@given(
    arrays(np.float64, 7, elements=st.floats(-5, 5, allow_nan=False, width=64)),
    st.integers(0, 2**31 - 1),
    st.floats(0, 1),
    st.floats(0, 10),
    st.floats(0, 3),
)
def test_perturbed_actions_stay_inside_bounds(a_c, seed, alpha, temperature, sigma):
    feats, acts, q = _memory(seed % 50, m=8, f=3)
    low = np.array([-1, -1, -1, -0.5, -0.5, -0.5, -1.0])
    high = np.array([1, 1, 1, 0.5, 0.5, 0.5, 1.0])
    cfg = PerturbationConfig(alpha=alpha, temperature=temperature, sigma=sigma, weight_floor=0.0)
    out = GraspPerturber(cfg, low, high).propose(a_c, feats, acts * 5, q, np.random.default_rng(seed))
    assert out.supported
    assert np.all(out.final_action >= low) and np.all(out.final_action <= high)


def test_grasp_perturber_outcome_and_diagnostics():
    feats, acts, q = _memory(3)
    cfg = PerturbationConfig(alpha=0.5, gamma=0.2, weight_floor=0.0)
    low, high = -np.full(7, 10.0), np.full(7, 10.0)
    p = GraspPerturber(cfg, low, high)
    a_c = np.zeros(7)
    out = p.propose(a_c, feats, acts, q, np.random.default_rng(0))
    ref = lwme(feats, acts, q, 0.2)
    np.testing.assert_allclose(out.mean, ref.mean)
    np.testing.assert_allclose(out.cov, ref.cov)
    np.testing.assert_array_equal(out.original, a_c)
    again = p.propose(a_c, feats, acts, q, np.random.default_rng(0))
    np.testing.assert_array_equal(out.final_action, again.final_action)  # same seed, same action
    assert not np.allclose(out.final_action, a_c)
    d = out.diagnostics()
    assert isinstance(d, LWMEDiagnostics) and d.supported and d.n_eff == ref.n_eff

    mem = ExperienceMemory()
    none = p.propose_for_task(a_c, mem, "spatial/0", q, np.random.default_rng(0))
    assert not none.supported and none.reason == REASON_EMPTY
    np.testing.assert_array_equal(none.final_action, a_c)
    mem.extend("spatial/0", feats, acts)
    via = p.propose_for_task(a_c, mem, "spatial/0", q, np.random.default_rng(0))
    np.testing.assert_array_equal(via.final_action, out.final_action)


def test_grasp_perturber_rejects_bad_input():
    cfg = PerturbationConfig()
    with pytest.raises(ValueError, match="low must be <= high"):
        GraspPerturber(cfg, np.ones(7), np.zeros(7))
    p = GraspPerturber(cfg, -np.ones(7), np.ones(7))
    feats, acts, q = _memory()
    with pytest.raises(ValueError, match=r"a_c must have shape \(7,\)"):
        p.propose(np.zeros(6), feats, acts, q, np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"actions must have shape \(M, 7\)"):
        p.propose(np.zeros(7), feats, acts[:, :6], q, np.random.default_rng(0))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(alpha=1.5), "PerturbationConfig.alpha must be in"),
        (dict(beta=-1), "PerturbationConfig.beta must be >= 0"),
        (dict(temperature=float("inf")), "PerturbationConfig.temperature must be finite"),
        (dict(sigma=-0.1), "PerturbationConfig.sigma"),
        (dict(gamma=-2), "PerturbationConfig.gamma"),
        (dict(lam=-1e-3), "PerturbationConfig.lam"),
        (dict(weight_floor=2), "PerturbationConfig.weight_floor"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PerturbationConfig(**kwargs)


def _direct_lwme(feats, acts, q, gamma):
    """Reference Eq. 4-6 from the (M, F) difference matrix, as written in the paper."""
    log_w = -gamma * np.sum((feats - q) ** 2, axis=1)
    w = softmax(log_w)
    mean = w @ acts
    return w, mean, np.cov(acts.T, aweights=w, bias=True).reshape(acts.shape[1], acts.shape[1])


wide = st.floats(-50, 50, allow_nan=False, width=64)


@given(
    memories(30, 4, 3, wide),
    arrays(np.float64, 4, elements=wide),
    st.floats(0, 5),
)
def test_fast_lwme_equals_the_difference_matrix_reference(mem, query, gamma):
    """The norm-expansion path (memory's cached ||v_i||², one mat-vec) equals Eq. 4-6 written out."""
    feats, acts = mem
    w, mean, cov = _direct_lwme(feats, acts, query, gamma)
    d2 = np.sum((feats - query) ** 2, axis=1)
    ref_log = -gamma * d2
    # Rounding of the expansion is ~eps * (||v_i||² + ||v_c||²) per distance.
    tol = gamma * 1e-13 * (np.sum(feats**2, axis=1) + query @ query + 1.0)
    assert np.all(np.abs(rbf_log_weights(feats, query, gamma) - ref_log) <= tol)
    assert np.all(rbf_log_weights(feats, query, gamma) <= 0.0)  # clipped at 0: no weight above 1
    memory = ExperienceMemory()
    memory.extend("t", feats, acts)
    p = GraspPerturber(PerturbationConfig(gamma=gamma, weight_floor=0.0), -np.ones(3), np.ones(3))
    fast = p.propose_for_task(np.zeros(3), memory, "t", query, np.random.default_rng(0))
    slow = p.propose(np.zeros(3), feats, acts, query, np.random.default_rng(0))
    res = lwme(feats, acts, query, gamma)
    for out in (fast, slow):
        assert out.supported
        np.testing.assert_allclose(out.mean, mean, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(out.cov, cov, rtol=1e-8, atol=1e-9)
        assert out.max_raw_weight == pytest.approx(np.exp(ref_log.max()), rel=1e-9, abs=1e-300)
    np.testing.assert_allclose(res.weights, w, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(fast.final_action, slow.final_action)  # same numbers either path


def test_query_equal_to_a_memory_has_raw_weight_one():
    feats, acts, _ = _memory(5)
    res = lwme(feats, acts, feats[3].copy(), gamma=2.0)
    assert res.max_raw_weight == pytest.approx(1.0, abs=1e-12) and res.max_raw_weight <= 1.0
    assert int(np.argmax(res.weights)) == 3


def test_overflowing_squared_norms_fall_back_to_the_difference_form():
    _, acts, _ = _memory(6, m=5, f=3, d=2)
    offsets = np.random.default_rng(6).normal(size=(5, 3))
    huge = 1e160 + offsets * 1e150  # ||v_i||² overflows to inf; ||v_i - v_c||² ~ 1e300 does not
    q = huge[2] + 1e149
    d2 = np.sum((huge - q) ** 2, axis=1)
    with np.errstate(over="ignore"):
        assert np.all(np.isfinite(d2)) and not np.all(np.isfinite(np.sum(huge**2, axis=1)))
    np.testing.assert_allclose(rbf_log_weights(huge, q, 1e-300), -1e-300 * d2, rtol=1e-12)
    res = lwme(huge, acts, q, 1e-300)
    assert res.supported and int(np.argmax(res.weights)) == 2
    np.testing.assert_allclose(res.weights, softmax(-1e-300 * d2), rtol=1e-9)


def test_propose_for_task_checks_the_query():
    feats, acts, q = _memory(7)
    mem = ExperienceMemory()
    mem.extend("t", feats, acts)
    p = GraspPerturber(PerturbationConfig(), -np.ones(7), np.ones(7))
    with pytest.raises(ValueError, match=r"query must have shape \(6,\)"):
        p.propose_for_task(np.zeros(7), mem, "t", q[:4], np.random.default_rng(0))
    with pytest.raises(ValueError, match="query must be finite"):
        p.propose_for_task(np.zeros(7), mem, "t", np.full(6, np.nan), np.random.default_rng(0))
    with pytest.raises(ValueError, match=r"a_c must have shape \(7,\)"):
        p.propose_for_task(np.zeros(3), mem, "t", q, np.random.default_rng(0))
