"""Paired row-vs-baseline statistics: exact McNemar against scipy's binomial test, the paired
bootstrap's invariants (swapping rows flips the sign, identical rows give zero and p = 1), and the
pairing of JSONL lines by (task, initial state, seed)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.stats import binomtest

from sct_core.evaluation.paired import (
    mcnemar_exact,
    paired_bootstrap,
    paired_from_json,
    paired_stats,
    paired_table,
    paired_to_json,
)

outcomes = st.lists(st.tuples(st.booleans(), st.booleans()), min_size=1, max_size=60)


@given(st.integers(0, 80), st.integers(0, 80))
def test_mcnemar_is_the_two_sided_binomial_test_on_discordant_pairs(b, c):
    expected = 1.0 if b + c == 0 else binomtest(b, b + c, 0.5, alternative="two-sided").pvalue
    assert mcnemar_exact(b, c) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_mcnemar_known_values_and_bad_input():
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(5, 5) == 1.0
    assert mcnemar_exact(0, 6) == pytest.approx(2 / 64)
    with pytest.raises(ValueError, match="must be >= 0"):
        mcnemar_exact(-1, 2)
    with pytest.raises(ValueError, match="integers"):
        mcnemar_exact(1.5, 2)


def _lines(row: str, results: list[bool], suite: str = "spatial") -> list[dict]:
    return [
        {
            "row": row,
            "env": "embedded",
            "suite": suite,
            "task_id": i % 4,
            "init_state": i // 4,
            "seed": 1000 + i,
            "protocol": "first-success",
            "outcome": "success" if ok else "failure",
        }
        for i, ok in enumerate(results)
    ]


@given(outcomes)
def test_swapping_the_rows_flips_the_sign(pairs):
    a = np.array([p[0] for p in pairs])
    b = np.array([p[1] for p in pairs])
    lo, hi = paired_bootstrap(a, b)
    lo2, hi2 = paired_bootstrap(b, a)
    assert (lo2, hi2) == (-hi, -lo)
    assert lo <= a.mean() - b.mean() <= hi
    ab = paired_stats(_lines("x", list(a)) + _lines("y", list(b)), baseline="y")[0]
    ba = paired_stats(_lines("x", list(a)) + _lines("y", list(b)), baseline="x")[0]
    assert ab.diff == -ba.diff
    assert (ab.ci_low, ab.ci_high) == (-ba.ci_high, -ba.ci_low)
    assert (ab.row_only, ab.baseline_only) == (ba.baseline_only, ba.row_only)
    assert ab.p_value == ba.p_value


@given(st.lists(st.booleans(), min_size=1, max_size=60))
def test_identical_rows_give_zero_difference_and_p_one(results):
    s = paired_stats(_lines("all", results) + _lines("none", results), baseline="none")[0]
    assert s.diff == 0.0 and (s.ci_low, s.ci_high) == (0.0, 0.0)
    assert s.p_value == 1.0
    assert s.row_only == s.baseline_only == 0
    assert s.both + s.neither == s.n_pairs == len(results)


def test_the_bootstrap_is_seeded_and_brackets_a_clear_difference():
    a, b = np.ones(40), np.r_[np.ones(10), np.zeros(30)]
    assert paired_bootstrap(a, b) == paired_bootstrap(a, b)
    lo, hi = paired_bootstrap(a, b)
    assert 0.5 < lo <= 0.75 <= hi < 0.95
    assert all(np.isnan(paired_bootstrap(np.array([]), np.array([]))))


def test_pairs_are_matched_by_episode_not_by_position():
    base = _lines("none", [True, False, True, False])
    row = list(reversed(_lines("ab", [True, True, True, False])))  # other order, same episodes
    row.append({**row[0], "task_id": 99})  # an episode the baseline never ran: no pair
    s = paired_stats(base + row, baseline="none")[0]
    assert (s.n_pairs, s.both, s.row_only, s.baseline_only, s.neither) == (4, 2, 1, 0, 1)
    assert s.diff == pytest.approx(0.25)


def test_errors_leave_the_pair_out_and_suites_pool_into_an_average():
    base = _lines("none", [True, False], "spatial") + _lines("none", [True, True], "object")
    row = _lines("all", [True, True], "spatial") + _lines("all", [False, True], "object")
    row[0] = {**row[0], "outcome": "error"}
    stats = paired_stats(base + row, baseline="none")
    by = {s.suite: s for s in stats}
    assert list(by) == ["spatial", "object", "average"]
    assert by["spatial"].n_pairs == 1 and by["average"].n_pairs == 3
    assert (by["average"].row_only, by["average"].baseline_only) == (1, 1)
    assert paired_stats(row, baseline="none") == []  # no baseline row


def test_json_round_trip_and_table():
    stats = paired_stats(_lines("none", [True, False, False]) + _lines("ab", [True, True, True]))
    assert paired_from_json(paired_to_json(stats)) == stats
    table = paired_table(stats)
    assert "| spatial | A+B vs baseline | 3 | 1 | 2 | 0 | 0 | +66.7 [" in table
    assert table.endswith("| 0.500 |")
