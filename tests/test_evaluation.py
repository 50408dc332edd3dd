"""`vla-sct eval` / `sweep` on the real tabletop benchmark: results independent of the worker
count and backend (inline, process pool, Ray), resume after a kill, recording modes, tables with
Wilson intervals checked against scipy, and the sweep plot."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.stats import binomtest

from sct_core.evaluation.commands import eval_main, parse_values, resolve_param, sweep_main
from sct_core.evaluation.results import ResultsStore
from sct_core.evaluation.tables import aggregate, detail_table, table1, wilson_interval
from sct_core.memory import ExperienceMemory
from sct_core.recording import read_recording

# Small but real: one spatial task, 3 evaluated init states, 1 warm-up episode, rounds of 2 so that
# the memory merges between rounds matter, a step cap to keep episodes short.
SMALL = [
    "--suite", "spatial", "--tasks", "0", "--episodes-per-task", "3", "--warmup-episodes", "1",
    "--round-size", "2", "--max-steps", "60", "--image-size", "64", "--record", "none",
]  # fmt: skip
VOLATILE = ("wall_time_s",)
ROWS = ("none", "ab", "c", "all")


def episodes(out: Path) -> dict[tuple, dict]:
    lines = ResultsStore(out).read_episodes()
    return {(e["row"], e["episode_id"]): {k: v for k, v in e.items() if k not in VOLATILE} for e in lines}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The ablation run with one in-process worker, everything else compares against it."""
    out = tmp_path_factory.mktemp("ref")
    assert (
        eval_main([*SMALL, "--modules", "ablation", "--out", str(out), "--save-memory", str(out / "m.npz")])
        == 0
    )
    return out


def test_reference_run_outputs(reference):
    eps = episodes(reference)
    rows = [r for r, _ in eps]
    assert rows.count("warmup") == 1 and all(rows.count(m) == 3 for m in ("none", "ab", "c", "all"))
    warm = next(e for (r, _), e in eps.items() if r == "warmup")
    assert warm["init_state"] == 49 and warm["modules"] == "none"  # disjoint from states 0..2
    assert {e["init_state"] for (r, _), e in eps.items() if r != "warmup"} == {0, 1, 2}
    assert not any(e["outcome"] == "error" for e in eps.values())
    summary = json.loads((reference / "summary.json").read_text())
    assert summary["episodes"] == 12 and summary["episodes_per_task"] == 3
    by_row = {r["row"]: r for r in summary["rows"] if r["suite"] == "spatial"}
    assert by_row["none"]["gate_rate"] == 0 and by_row["none"]["perturbed_steps"] == 0
    assert by_row["none"]["speedup_steps"] == 1.0
    for row, stat in by_row.items():
        ok = sum(e["outcome"] == "success" for (r, _), e in eps.items() if r == row)
        assert stat["successes"] == ok and stat["n"] == 3
    md = (reference / "results.md").read_text()
    assert "vla-sct eval" in md and "| spatial | baseline | no | no | 3 |" in md
    assert ExperienceMemory.load(reference / "m.npz").tasks() == ["spatial/0"]  # warm-up/online successes


def test_resume_with_other_settings_is_refused(reference, capsys):
    argv = [*SMALL, "--modules", "ablation", "--out", str(reference)]
    argv[argv.index("--episodes-per-task") + 1] = "2"
    assert eval_main([*argv, "--sct.tau", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "holds a run with other settings (episodes_per_task, rows)" in err
    assert len(ResultsStore(reference).read_episodes()) == 13  # untouched


@pytest.mark.slow
def test_two_workers_give_identical_results_and_record_failures(reference, tmp_path):
    rec = tmp_path / "rrd"
    argv = [*SMALL, "--modules", "ablation", "--workers", "2", "--out", str(tmp_path / "o")]
    argv += ["--save-memory", str(tmp_path / "m.npz")]
    argv[argv.index("--record") + 1] = "failures"
    assert eval_main([*argv, "--record-dir", str(rec), "--record-codec", "jpeg"]) == 0
    assert episodes(tmp_path / "o") == episodes(reference)  # the codec is not part of the result
    assert ExperienceMemory.load(tmp_path / "m.npz") == ExperienceMemory.load(reference / "m.npz")
    failures = [e for (r, _), e in episodes(reference).items() if r != "warmup" and e["outcome"] != "success"]
    files = sorted(rec.glob("*.rrd"))
    assert len(files) == len(failures) > 0  # one kept file per failed episode, none for successes
    stored = read_recording(files[0]).components["camera/agentview"]
    assert "EncodedImage:blob" in stored and "VideoStream:sample" not in stored  # --record-codec jpeg


@pytest.mark.slow
def test_ray_backend_matches(reference, tmp_path):
    out = tmp_path / "ray"
    assert (
        eval_main([*SMALL, "--modules", "all", "--backend", "ray", "--workers", "2", "--out", str(out)]) == 0
    )
    ref = {k: v for k, v in episodes(reference).items() if k[0] in ("warmup", "all")}
    assert episodes(out) == ref


@pytest.mark.slow
def test_killed_run_resumes_without_loss(reference, tmp_path):
    out = tmp_path / "resume"
    argv = [*SMALL, "--modules", "all", "--out", str(out)]
    cmd = [sys.executable, "-m", "sct_core.cli", "eval", *argv]
    env = {**os.environ, "MUJOCO_GL": "egl"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    jsonl = out / "episodes.jsonl"
    # kill it mid-row: after the warm-up and one evaluated episode, before the row is done
    while time.time() < deadline and proc.poll() is None:
        if jsonl.exists() and len(jsonl.read_text().splitlines()) >= 2:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run finished before it could be interrupted"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(ResultsStore(out).read_episodes())
    assert 2 <= done_before < 4
    with open(jsonl, "a") as f:
        f.write('{"row": "all", "torn line')  # what a kill in the middle of a write leaves
    assert eval_main(argv) == 0
    ref = {k: v for k, v in episodes(reference).items() if k[0] in ("warmup", "all")}
    assert episodes(out) == ref
    assert not list((out / "pending").glob("*.npz"))


def test_first_state_evaluates_later_states_and_warms_up_below_them(tmp_path):
    out = tmp_path / "late"
    argv = [*SMALL, "--modules", "none", "--first-state", "48", "--episodes-per-task", "2"]
    assert eval_main([*argv, "--warmup-episodes", "1", "--out", str(out)]) == 0
    rows = ResultsStore(out).read_episodes()
    assert sorted(e["init_state"] for e in rows if e["row"] == "none") == [48, 49]
    assert [e["init_state"] for e in rows if e["row"] == "warmup"] == [47]
    assert json.loads((out / "summary.json").read_text())["first_state"] == 48


def test_sweep_plot_and_table(tmp_path):
    out = tmp_path / "sweep"
    argv = [*SMALL, "--episodes-per-task", "2", "--warmup-episodes", "0", "--out", str(out)]
    assert sweep_main([*argv, "--param", "quality_threshold", "--values", "0,1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    pooled = {r["row"]: r for r in summary["rows"] if r["suite"] == "spatial"}
    # quality is in [0, 1]: threshold 0 never opens the gate, threshold 1 always does
    assert pooled["quality_threshold=0"]["gate_rate"] == 0.0
    assert pooled["quality_threshold=1"]["gate_rate"] == 1.0
    img = matplotlib.image.imread(out / "sweep.png")
    assert img.ndim == 3 and img.shape[0] > 200 and img.std() > 0.01
    assert "![sweep](sweep.png)" in (out / "results.md").read_text()


def test_cli_errors_name_the_argument(tmp_path, capsys):
    with pytest.raises(SystemExit):
        eval_main(["--episodes-per-task", "0", "--out", str(tmp_path)])
    assert "--episodes-per-task must be >= 1, got 0" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        eval_main(["--suite", "kitchen", "--out", str(tmp_path), "--record", "none"])
    assert exit_.value.code == 2 and "unknown suite 'kitchen' for --env embedded" in capsys.readouterr().err
    assert eval_main([*SMALL, "--episodes-per-task", "50", "--out", str(tmp_path)]) == 2
    assert "exceeds the 50 initial states" in capsys.readouterr().err
    assert eval_main([*SMALL, "--first-state", "45", "--episodes-per-task", "6", "--out", str(tmp_path)]) == 2
    assert "--first-state 45 + --episodes-per-task 6 exceeds the 50 initial states" in capsys.readouterr().err
    assert sweep_main(["--param", "alfa", "--values", "1", "--out", str(tmp_path)]) == 2
    assert "unknown config field 'alfa'" in capsys.readouterr().err
    assert resolve_param("alpha") == "perturbation.alpha" and resolve_param("tau") == "tau"
    assert parse_values(("0.5,0.6", "0.7")) == [0.5, 0.6, 0.7]
    with pytest.raises(ValueError, match="numbers"):
        parse_values(("0.5,x",))


# -- tables ------------------------------------------------------------------------------------
@pytest.mark.parametrize(("k", "n"), [(0, 10), (5, 10), (10, 10), (83, 100), (1, 3)])
def test_wilson_matches_scipy(k, n):
    ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(wilson_interval(k, n), (ref.low, ref.high), atol=1e-9)


@given(st.integers(1, 500).flatmap(lambda n: st.tuples(st.integers(0, n), st.just(n))))
def test_wilson_contains_estimate(kn):
    k, n = kn
    lo, hi = wilson_interval(k, n)
    assert 0 <= lo <= k / n <= hi <= 1
    lo4, hi4 = wilson_interval(4 * k, 4 * n)
    assert hi4 - lo4 < hi - lo  # four times the data: a narrower interval


def test_wilson_rejects_bad_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(4, 3)


def _ep(row, suite, outcome, steps, wall=1.0, gate=False, stop=False, early=False, pert=0):
    return {
        "row": row, "suite": suite, "outcome": outcome, "steps": steps, "wall_time_s": wall,
        "gate_activated": gate, "self_stopped": stop, "early_stop": early, "perturbed_steps": pert,
    }  # fmt: skip


def test_aggregate_counts_and_speedups():
    eps = [
        _ep("none", "goal", "success", 100, 2.0),
        _ep("none", "goal", "failure", 300, 4.0),
        _ep("all", "goal", "success", 50, 1.0, gate=True, stop=True, pert=7),
        _ep("all", "goal", "failure", 150, 2.0, stop=True, early=True),
        _ep("none", "long", "error", 0, 0.0),
        _ep("all", "long", "success", 10, 0.5),
    ]
    stats = {(s.row, s.suite): s for s in aggregate(eps)}
    g = stats[("all", "goal")]
    assert (g.n, g.successes, g.self_stops, g.early_stops, g.perturbed_steps) == (2, 1, 2, 1, 7)
    assert g.gate_rate == 0.5 and g.speedup_steps == 2.0 and g.speedup_wall == 2.0 and g.steps_saved == 100
    # an error is a set-up failure, not a result: counted apart, outside the success denominator
    long_ = stats[("none", "long")]
    assert (long_.errors, long_.n, long_.successes) == (1, 0, 0) and np.isnan(long_.success_rate)
    none_avg = stats[("none", "average")]
    assert (none_avg.n, none_avg.successes, none_avg.errors, none_avg.success_rate) == (2, 1, 1, 0.5)
    avg = stats[("all", "average")]
    assert avg.n == 3 and avg.successes == 2
    t1 = table1(list(stats.values()))
    assert t1.splitlines()[0] == "| modules | goal | long | average |"
    assert "| VLA-SCT (A+B+C) | 50.0 / 2.00x |" in t1
    assert "| baseline | 50.0 / 1.00x | - / - (1 errors) | 50.0 / 1.00x (1 errors) |" in t1
    detail = detail_table(list(stats.values()))
    assert "| goal | VLA-SCT (A+B+C) | yes | yes | 2 | 50.0 [9.5, 90.5] |" in detail
    long_line = next(line for line in detail.splitlines() if line.startswith("| long | baseline |"))
    assert long_line.startswith("| long | baseline | no | no | 0 | - [0.0, 100.0] | - | - |")
    assert long_line.endswith("| 1 |")  # the errors column
    controls = aggregate(
        [*eps, _ep("ab-shuffled", "goal", "success", 90), _ep("random-stop", "goal", "failure", 40)]
    )
    detail = detail_table(controls)
    assert "| goal | ab-shuffled | yes, shuffled actions | no | 1 |" in detail
    assert "| goal | random-stop | no | random stop | 1 |" in detail


def test_frozen_memory_is_not_updated_and_loads_back(tmp_path):
    """--frozen-memory: the rows use only the warm-up memory; --memory loads a saved one."""
    first = tmp_path / "first"
    argv = [*SMALL, "--modules", "c", "--episodes-per-task", "2", "--frozen-memory"]
    assert eval_main([*argv, "--out", str(first), "--save-memory", str(tmp_path / "m.npz")]) == 0
    warm = ExperienceMemory.load(next((first / "memory").glob("warmup-r*.npz")))
    saved = ExperienceMemory.load(tmp_path / "m.npz")
    assert saved == warm and saved.tasks() == ["spatial/0"]  # the warm-up episode succeeded
    again = [*argv, "--warmup-episodes", "0", "--memory", str(tmp_path / "m.npz")]
    assert (
        eval_main([*again, "--out", str(tmp_path / "second"), "--save-memory", str(tmp_path / "m2.npz")]) == 0
    )
    assert ExperienceMemory.load(tmp_path / "m2.npz") == saved
    # same memory, same episodes: the same outcomes as the first run
    strip = lambda d: {k[1]: (e["outcome"], e["steps"]) for k, e in d.items() if k[0] == "c"}  # noqa: E731
    assert strip(episodes(tmp_path / "second")) == strip(episodes(first))


def test_policy_args_reach_the_policy(tmp_path):
    """`--policy-args name=value` pairs are passed to the policy factory (expert: every episode
    succeeds where the default knobs would not be guaranteed to)."""
    out = tmp_path / "o"
    argv = [*SMALL, "--max-steps", "220", "--warmup-episodes", "0", "--modules", "none"]
    assert eval_main([*argv, "--policy-args", "preset=expert", "--out", str(out)]) == 0
    eps = episodes(out).values()
    assert len(eps) == 3 and all(e["outcome"] == "success" for e in eps)
    bad = tmp_path / "bad"  # a bad value stops the run before its first episode (issue #11)
    assert eval_main([*argv, "--policy-args", "preset=nonsense", "--out", str(bad)]) == 2
    assert not episodes(bad)


def test_rows_keep_only_the_memory_their_modules_read_and_their_episodes_are_unchanged(reference, tmp_path):
    """Without --save-memory a row merges only what its own modules read (B: the pairs, C: the
    success images; the baseline: nothing), and every episode is the one of the reference run,
    whose --save-memory made every row keep its whole memory."""
    out = tmp_path / "lean"
    assert eval_main([*SMALL, "--modules", "ablation", "--out", str(out)]) == 0
    assert episodes(out) == episodes(reference)
    store, ref = ResultsStore(out), ResultsStore(reference)
    warm = store.load_checkpoint("warmup")[1]
    assert warm == ref.load_checkpoint("warmup")[1]
    key = "spatial/0"
    wins = {
        r: sum(e["outcome"] == "success" for (row, _), e in episodes(out).items() if row == r) for r in ROWS
    }
    assert all(wins[r] > 0 for r in ROWS)  # every row had a success whose delta was kept or left
    for row, (pairs, images) in {"none": (0, 0), "ab": (1, 0), "c": (0, 1), "all": (1, 1)}.items():
        full, lean = ref.load_checkpoint(row)[1], store.load_checkpoint(row)[1]
        grown_steps = full.num_steps(key) - warm.num_steps(key)
        grown_images = full.num_images(key) - warm.num_images(key)
        assert grown_steps > 0 and grown_images > 0  # the reference row grew both parts
        assert lean.num_steps(key) == warm.num_steps(key) + pairs * grown_steps, row
        assert lean.num_images(key) == warm.num_images(key) + images * grown_images, row
