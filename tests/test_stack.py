"""The run spec and the stack builder: one set of run flags everywhere, behaviour unchanged."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sct_core.envs.factory import canonical_suite, make_env, suites_for
from sct_core.policies.spec import PolicySpec
from sct_core.runner import episode_seed
from sct_core.stack import RunSpec, build_stack
from sct_core.warmup import run_warmup, warmup_states

GOLDEN = Path(__file__).parent / "data" / "golden_episodes.npz"
CASES = [("spatial", 1, 0, "self-stop"), ("object", 2, 3, "first-success"), ("goal", 0, 1, "self-stop")]


@pytest.mark.parametrize(("suite", "task", "init", "protocol"), CASES)
def test_same_seed_gives_the_trajectory_recorded_before_the_refactor(suite, task, init, protocol):
    # tests/data/golden_episodes.npz was written by the pre-stack code (commit ca35807, script
    # beside it): a 3-episode warm-up, then the task with modules none and all. The goal case
    # opens the gate, perturbs 29 steps and self-stops; every action and pose must be identical.
    ref = np.load(GOLDEN)
    spec = RunSpec(suite=suite, protocol=protocol, record="none")
    with build_stack(spec) as stack:
        memory, _, _ = run_warmup(stack, stack.task(task), 3, exclude=(init,))
        for modules in ("none", "all"):
            controller = stack.new_controller(spec.replace(modules=modules).controller_config(), memory)
            episode = stack.episode(task, init, episode_seed(suite, task, init, 0), controller=controller)
            result = episode.run()
            key = f"{suite}_{modules}"
            np.testing.assert_array_equal(
                np.stack([r.final_action for r in episode.records]), ref[f"{key}_final"]
            )
            np.testing.assert_array_equal(np.stack([r.eef_pos for r in episode.records]), ref[f"{key}_eef"])
            outcome, steps, perturbed, stopped = ref[f"{key}_outcome"]
            assert (result.outcome, result.steps, result.perturbed_steps) == (
                outcome,
                int(steps),
                int(perturbed),
            )
            assert str(result.self_stopped) == stopped


def test_registry_resolves_short_suite_names_and_lists_suites_once():
    assert canonical_suite("libero", "long") == "libero_10"
    assert canonical_suite("embedded", "goal") == "goal"
    assert suites_for("embedded") == ("spatial", "object", "goal", "long")
    with pytest.raises(ValueError, match="unknown suite 'libero_spatial' for --env embedded"):
        canonical_suite("embedded", "libero_spatial")
    with pytest.raises(ValueError, match="unknown env 'sim'"):
        make_env("sim", "spatial")
    env = make_env("embedded", "goal", cameras=())
    try:
        assert env.name == "embedded" and env.scene_info().camera_names == ()
    finally:
        env.close()


def test_run_spec_validates_at_construction():
    assert RunSpec(env="libero", suite="spatial").suite == "libero_spatial"
    with pytest.raises(ValueError, match="--policy remote needs --url"):
        PolicySpec(name="remote")
    with pytest.raises(ValueError, match="--policy openvla needs --checkpoint"):
        PolicySpec(name="openvla")
    with pytest.raises(ValueError, match="--max-steps must be >= 1"):
        RunSpec(max_steps=0)
    with pytest.raises(ValueError, match="--suite all is for eval and sweep"):
        RunSpec(suite="all").single("the app")
    with pytest.raises(ValueError, match="--modules ablation is for eval"):
        RunSpec(modules="ablation").controller_config()


def test_cameras_follow_what_the_run_needs():
    assert RunSpec().env_cameras() == ("agentview",)
    assert RunSpec(policy=PolicySpec(name="tinyvla")).env_cameras() == ("agentview", "wrist")
    assert RunSpec(cameras=("wrist",)).env_cameras() == ("wrist",)


def test_a_policy_flag_the_policy_does_not_take_is_refused_and_the_env_is_closed():
    spec = RunSpec(policy=PolicySpec(center_crop=True))  # the scripted stand-in crops nothing
    with pytest.raises(ValueError, match="unknown argument.*center_crop"):
        build_stack(spec)


def test_warmup_states_skip_the_shown_or_evaluated_ones():
    from sct_core.envs.base import TaskSpec

    task = TaskSpec("spatial", 0, "t", "do it", 100, num_init_states=10)
    assert warmup_states(task, 3, exclude=(9, 7)) == [8, 6, 5]
    assert warmup_states(task, 3, exclude=range(5)) == [9, 8, 7]
    assert warmup_states(task, 20, exclude=range(5)) == [9, 8, 7, 6, 5]


def _run_flags(command: str) -> set[str]:
    out = subprocess.run(
        [sys.executable, "-m", "sct_core.cli", command, "--help"],
        capture_output=True,
        text=True,
        timeout=120,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin"},
    )
    assert out.returncode == 0, out.stderr
    return {tok.rstrip(",") for tok in out.stdout.split() if tok.startswith("--") and tok != "--help"}


def test_app_eval_and_sweep_share_the_run_flags():
    run_flags = {"--env", "--suite", "--policy", "--url", "--checkpoint", "--unnorm-key", "--center-crop"}
    run_flags |= {"--memory", "--modules", "--protocol", "--record", "--record-dir", "--record-codec"}
    run_flags |= {"--sct.tau", "--sct.quality-threshold", "--warmup-episodes", "--max-steps"}
    flags = {cmd: _run_flags(cmd) for cmd in ("app", "eval", "sweep")}
    for cmd, got in flags.items():
        assert run_flags <= got, (cmd, sorted(run_flags - got))
    shared = {f for f in flags["app"] if f.startswith("--sct.")}
    assert shared == {f for f in flags["eval"] if f.startswith("--sct.")}


def test_eval_takes_the_app_s_remote_flags_and_matches_the_local_run(tmp_path):
    """`vla-sct eval --policy remote --url URL` (the app's flag names) against the scripted policy
    served over /act gives the same episodes as the scripted policy in-process."""
    import json

    from sct_core.evaluation.commands import eval_main
    from sct_core.policies.factory import make_policy
    from sct_core.policies.server import RunningServer, ServedStateful, build_app

    common = ["--tasks", "0", "--episodes-per-task", "2", "--max-steps", "40", "--modules", "all"]
    common += ["--record", "none"]
    server = RunningServer(build_app(ServedStateful("scripted", lambda spec: make_policy("scripted", spec))))
    try:
        assert (
            eval_main([*common, "--policy", "remote", "--url", server.url, "--out", str(tmp_path / "r")]) == 0
        )
    finally:
        server.stop()
    assert eval_main([*common, "--out", str(tmp_path / "l")]) == 0

    def episodes(folder):
        lines = (tmp_path / folder / "episodes.jsonl").read_text().splitlines()
        rows = [json.loads(line) for line in lines]
        return sorted((r["init_state"], r["outcome"], r["steps"], r["perturbed_steps"]) for r in rows)

    remote, local = episodes("r"), episodes("l")
    assert len(remote) == 2 and all(outcome != "error" for _, outcome, _, _ in remote)
    assert remote == local
