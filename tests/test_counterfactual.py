"""`eval --counterfactual` (sct_core/evaluation/counterfactual.py) on the real embedded benchmark: the
modules-off branch starts at the first intervention, and (since SCT executes the policy's own
actions until it intervenes) ends exactly as the same episode run without SCT from the start."""

from __future__ import annotations

import dataclasses
import json

import pytest

from sct_core.config import with_modules
from sct_core.evaluation.commands import eval_main
from sct_core.evaluation.counterfactual import (
    counterfactual_stats,
    counterfactual_table,
    effect,
    run_with_branch,
)
from sct_core.stack import RunSpec, build_stack

TASK = 1


def test_effect_names_what_the_intervention_did():
    assert effect("success", "failure") == "helped"
    assert effect("failure", "success") == "hurt"
    assert effect("success", "success") == effect("failure", "failure") == "no change"
    assert effect("error", "success") == "error"


def test_stats_count_only_intervened_episodes_per_row_and_suite_and_pool():
    def ep(row, suite, cf, perturbed=0, stopped=False):
        return {
            "row": row,
            "suite": suite,
            "counterfactual": cf,
            "perturbed_steps": perturbed,
            "self_stopped": stopped,
        }

    episodes = [
        ep("all", "spatial", {"effect": "helped"}, perturbed=5),
        ep("all", "spatial", {"effect": "hurt"}, stopped=True),
        ep("all", "spatial", {"effect": "no change"}, perturbed=2),
        # an older run's branch at a gate that opened but never perturbed: no intervention
        ep("all", "spatial", {"trigger": "gate", "effect": "no change"}),
        ep("all", "goal", {}),  # nothing intervened
        ep("all", "goal", {"error": "remote policy ... cannot be forked"}, perturbed=1),
        ep("none", "spatial", {}),
    ]
    stats = {(s.row, s.suite): s for s in counterfactual_stats(episodes)}
    assert set(stats) == {("all", "spatial"), ("all", "goal"), ("all", "average")}  # no row without branches
    s = stats[("all", "spatial")]
    assert (s.episodes, s.intervened, s.no_intervention) == (4, 3, 1)
    assert (s.branched, s.helped, s.hurt, s.no_change, s.errors) == (3, 1, 1, 1, 0)
    assert s.net == 0.0 and s.changed_rate == pytest.approx(2 / 3)
    g = stats[("all", "goal")]
    assert (g.episodes, g.intervened, g.no_intervention, g.branched, g.errors) == (2, 1, 1, 0, 1)
    pooled = stats[("all", "average")]
    assert (pooled.episodes, pooled.intervened, pooled.no_intervention, pooled.no_change) == (6, 4, 2, 1)
    table = counterfactual_table(list(stats.values()))
    assert "| spatial | all | 4 | 1 | 3 | 3 | 1 | 1 | 1 | 0 |" in table


@pytest.fixture(scope="module")
def stack():
    spec = RunSpec(suite="spatial", image_size=64, record="none", protocol="self-stop", max_steps=90)
    st = build_stack(spec)
    for init in range(40, 44):
        warm = st.episode(TASK, init, init, protocol="first-success")
        warm.run()
        st.memory.merge(warm.memory_delta())
    yield st
    st.close()


def bare_result(stack, init, seed):
    controller = stack.new_controller(with_modules(stack.controller.config, "none"))
    return stack.episode(TASK, init, seed, controller=controller).run()


@pytest.mark.parametrize("trigger", ["perturb", "stop"])
def test_branch_starts_at_the_first_intervention_and_matches_a_run_without_sct(stack, trigger):
    cfg = stack.controller.config
    if trigger == "stop":  # no gate; a low tau makes module C stop once it may
        cfg = dataclasses.replace(cfg, quality_threshold=0.0, tau=0.3)
    controller = stack.new_controller(cfg)
    checked = 0
    for init in range(6):
        episode = stack.episode(TASK, init, 10 + init, controller=controller)
        result = run_with_branch(episode)
        cf = result.counterfactual
        first = next((r.step for r in episode.records if (r.perturbed or r.stop)), None)
        if first is None:
            assert cf == {}  # nothing intervened: nothing to compare
            continue
        assert cf["trigger"] == trigger and cf["step"] == first
        bare = bare_result(stack, init, 10 + init)
        assert (cf["outcome"], cf["steps"]) == (bare.outcome, bare.steps)
        assert cf["effect"] == effect(result.outcome, bare.outcome)
        if trigger == "stop":
            assert result.self_stopped and result.steps < cf["steps"]  # the branch ran on past the stop
        checked += 1
        if checked == 2:
            break
    assert checked == 2


def test_no_branch_without_an_intervention(stack):
    controller = stack.new_controller(with_modules(stack.controller.config, "none"))
    result = run_with_branch(stack.episode(TASK, 0, 3, controller=controller))
    assert result.counterfactual == {} and result.outcome in ("success", "failure")


def test_eval_counterfactual_prints_and_saves_the_table(tmp_path, capsys):
    out = tmp_path / "cf"
    argv = [
        "--suite", "spatial", "--tasks", "1", "--episodes-per-task", "2", "--warmup-episodes", "3",
        "--modules", "ablation", "--protocol", "self-stop", "--max-steps", "60", "--image-size", "64",
        "--record", "none", "--counterfactual", "--out", str(out),
    ]  # fmt: skip
    assert eval_main(argv) == 0
    printed = capsys.readouterr().out
    assert "Counterfactual" in printed and "| helped | hurt | no change |" in printed
    summary = json.loads((out / "summary.json").read_text())
    rows = {(r["row"], r["suite"]) for r in summary["counterfactual"]}
    assert ("all", "spatial") in rows and ("none", "spatial") not in rows
    lines = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert all(e["counterfactual"] == {} for e in lines if e["row"] in ("none", "warmup"))
    acted = [e for e in lines if e["row"] == "all" and e["perturbed_steps"] > 0]
    assert acted and all(e["counterfactual"]["trigger"] == "perturb" for e in acted)
    # a gate that opened without a perturbed step or a stop is no intervention: no branch
    idle = [e for e in lines if e["row"] == "all" and e["perturbed_steps"] == 0 and not e["self_stopped"]]
    assert all(e["counterfactual"] == {} for e in idle)
    pooled = next(r for r in summary["counterfactual"] if (r["row"], r["suite"]) == ("all", "spatial"))
    assert pooled["helped"] + pooled["hurt"] + pooled["no_change"] == pooled["branched"]
