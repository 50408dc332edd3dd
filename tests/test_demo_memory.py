"""The memory built from demonstrations (`vla-sct eval --memory-demos`, `sct_core.demo_memory`),
from a real `vla-sct collect` folder (1 task, 2 initial states, the embedded benchmark), against
independent references:

- the runner's own rule: the demo's stored actions played through a live `Episode` (the eval's
  episode loop, modules off), whose success adds to the memory what any policy's success adds
  (v from the controller, the executed actions, the termination frame at the first goal step).
  Same actions, same env: the two must agree bit for bit;
- the expert itself run live on the same (task, state, seed), its actions rounded to float32 as
  `vla-sct collect` rounds them before stepping: the same path, so again bit for bit. (Unrounded,
  the closed-loop expert drifts from the demo by up to 0.007 in an action and 0.03 in v on these
  two demos, against 0.34 between consecutive steps: docs/tuning.md);
- the dataset's own length: the pairs are the steps up to and including the first goal step.
"""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from sct_core.config import SCTConfig, with_modules
from sct_core.data.collect import main as collect_main
from sct_core.demo_memory import (
    DemoMemoryError,
    TrailRule,
    build_demo_memory,
    demo_folders,
)
from sct_core.evaluation.commands import eval_main
from sct_core.evaluation.eval_plan import DEMO_MEMORY_FILE
from sct_core.memory import ExperienceMemory
from sct_core.policies.spec import PolicySpec
from sct_core.records import episode_seed
from sct_core.runner import Episode
from sct_core.stack import RunSpec, build_stack

SUITE, TASK, STATES, SIZE = "spatial", 0, (10, 11), 64
KEY = f"{SUITE}/{TASK}"


def _collect(out, *extra):
    argv = ["--suite", SUITE, "--tasks", f"{TASK}-{TASK}", "--init-states", f"{STATES[0]}-{STATES[-1]}"]
    assert collect_main([*argv, *extra, "--out", str(out)], prog="vla-sct collect") == 0
    return out


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return _collect(tmp_path_factory.mktemp("demos") / SUITE)


@pytest.fixture(scope="module")
def stack():
    spec = RunSpec(
        suite=SUITE, image_size=SIZE, modules="none", record="none", policy=PolicySpec(preset="expert")
    )
    with build_stack(spec) as s:
        yield s


class StoredActions:
    """A policy that plays a demo's stored actions (the reference path's input)."""

    def __init__(self, actions):
        self.actions, self.t = actions, 0

    def reset(self, task, seed):
        self.t = 0

    def act(self, obs):
        self.t += 1
        return self.actions[self.t - 1].astype(np.float64)


def _live(stack, policy, scope: str) -> ExperienceMemory:
    """What the eval's episode loop adds to the memory for each demo state played by `policy(state)`."""
    memory = ExperienceMemory()
    for state in STATES:
        controller = stack.new_controller(with_modules(SCTConfig(memory_scope=scope), "none"))
        seed = episode_seed(SUITE, TASK, state, 0)
        episode = Episode(stack.env, policy(state), controller, TASK, state, seed, "first-success")
        assert episode.run().outcome == "success"
        memory.merge(episode.memory_delta())
    return memory


def _built(stack, folder, scope: str) -> tuple[ExperienceMemory, dict]:
    rule = TrailRule.of(SCTConfig(memory_scope=scope))
    return build_demo_memory(
        demo_folders([folder]), lambda suite: (stack.env, stack.features, stack.tasks()), rule
    )


def _stored(folder):
    (demo,) = demo_folders([folder])
    return {e.init_state: e.actions for e in demo.episodes()}


@pytest.mark.parametrize("scope", ["until-success", "grasp"])
def test_demo_memory_is_what_the_runner_stores_for_the_same_actions(stack, demos, scope):
    stored = _stored(demos)
    reference = _live(stack, lambda state: StoredActions(stored[state]), scope)
    built, provenance = _built(stack, demos, scope)
    assert built.tasks() == reference.tasks() == [KEY]
    assert np.array_equal(built.features(KEY), reference.features(KEY))
    assert np.array_equal(built.actions(KEY), reference.actions(KEY))
    assert np.array_equal(built.success_images(KEY), reference.success_images(KEY))
    assert built.success_images(KEY).shape == (2, SIZE, SIZE, 3)  # the run's render, not the stored 64x64
    lengths = [len(stored[s]) for s in STATES]
    if scope == "until-success":  # every step of a demo: it ends at its first goal step
        assert built.num_steps(KEY) == sum(lengths)
    else:  # the grasp scope keeps fewer: the approach and the grasp
        assert 0 < built.num_steps(KEY) < sum(lengths)
    assert provenance["tasks"][KEY] == {
        "demos": 2,
        "pairs": built.num_steps(KEY),
        "images": 2,
        "init_states": list(STATES),
    }


class Float32:
    """The expert with its actions rounded as the dataset stores them."""

    def __init__(self, policy):
        self.policy = policy

    def reset(self, task, seed):
        self.policy.reset(task, seed)

    def act(self, obs):
        return np.asarray(self.policy.act(obs), np.float32).astype(np.float64)


def test_demo_memory_is_what_the_expert_run_live_stores(stack, demos):
    reference = _live(stack, lambda state: Float32(stack.policy), "until-success")
    built, _ = _built(stack, demos, "until-success")
    assert built == reference  # features, actions and success images, in order


def test_features_do_not_depend_on_the_stored_image_size(stack, demos, tmp_path):
    small = _collect(tmp_path / "small", "--image-size", "32")
    a, _ = _built(stack, demos, "until-success")
    b, _ = _built(stack, small, "until-success")
    assert np.array_equal(a.features(KEY), b.features(KEY))
    assert np.array_equal(a.success_images(KEY), b.success_images(KEY))


def test_a_demo_that_does_not_replay_is_refused(stack, demos, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(demos, bad)
    (path,) = sorted(bad.glob("data/chunk-*/file-*.parquet"))
    table = pq.read_table(path)
    actions = np.asarray(table.column("action").to_pylist(), np.float32)
    actions[3, :3] = [1.0, -1.0, 1.0]  # one step of another motion
    column = pa.array(list(actions), type=table.schema.field("action").type)
    pq.write_table(table.set_column(table.column_names.index("action"), "action", column), path)
    with pytest.raises(
        DemoMemoryError, match=r"task 0, init state 10: the replay leaves the recorded path at step 4"
    ):
        _built(stack, bad, "until-success")


SMALL_EVAL = [
    "--suite", SUITE, "--tasks", str(TASK), "--episodes-per-task", "1", "--warmup-episodes", "0",
    "--modules", "none", "--image-size", str(SIZE), "--preset", "expert", "--record", "none",
]  # fmt: skip


def test_eval_starts_from_the_demos_and_records_their_provenance(stack, demos, tmp_path):
    out, saved = tmp_path / "run", tmp_path / "memory.npz"
    argv = [*SMALL_EVAL, "--frozen-memory", "--memory-demos", str(demos.parent), "--save-memory", str(saved)]
    assert eval_main([*argv, "--out", str(out)]) == 0
    stored = _stored(demos)
    reference = _live(stack, lambda state: StoredActions(stored[state]), "until-success")
    assert ExperienceMemory.load(saved) == reference  # frozen, no warm-up: the demos alone
    run = json.loads((out / "run.json").read_text())["memory_demos"]
    assert run["tasks"] == {
        KEY: {"demos": 2, "pairs": reference.num_steps(KEY), "images": 2, "init_states": list(STATES)}
    }
    (folder,) = run["folders"]
    assert folder["path"] == str(demos.resolve()) and folder["suite"] == SUITE and folder["demos_used"] == 2
    assert len(folder["source_sha256"]) == 64 and len(run["memory_sha256"]) == 64
    assert ExperienceMemory.load(out / DEMO_MEMORY_FILE) == reference


def test_a_resume_reuses_the_built_demo_memory(demos, tmp_path, monkeypatch, capsys):
    import sct_core.evaluation.eval_plan as plan

    out = tmp_path / "run"
    argv = [*SMALL_EVAL, "--memory-demos", str(demos), "--out", str(out)]
    assert eval_main(argv) == 0
    built = ExperienceMemory.load(out / DEMO_MEMORY_FILE)
    said = f"--memory-demos: {built.num_steps(KEY)} pairs and 2 success images over 1 tasks"
    assert f"{said} (built)" in capsys.readouterr().err  # the user sees what the demos gave

    def no_build(*args, **kwargs):
        raise AssertionError("built again")

    monkeypatch.setattr(plan, "build_demo_memory", no_build)
    assert eval_main([*argv, "--episodes-per-task", "2"]) == 2  # other settings: refused
    assert eval_main(argv) == 0  # the same run: resumed from its folder, nothing built
    assert f"{said} (loaded from {out / DEMO_MEMORY_FILE})" in capsys.readouterr().err
    (out / DEMO_MEMORY_FILE).write_bytes(b"torn")  # a damaged copy is not used: built again
    with pytest.raises(AssertionError, match="built again"):
        eval_main(argv)


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("missing", "--memory-demos {d}: no such folder"),
        ("empty", "--memory-demos {d}: not a demonstration dataset (no meta/info.json"),
        ("other suite", "demos of suite 'spatial', this run evaluates object"),
        ("other env", "demos of env 'libero', this run is on 'embedded'"),
    ],
)
def test_bad_demo_folders_stop_the_run_before_the_first_episode(demos, tmp_path, capsys, case, message):
    import shutil

    d, argv = tmp_path / "demos", list(SMALL_EVAL)
    if case == "empty":
        d.mkdir()
    elif case == "other suite":
        d = demos
        argv[argv.index(SUITE)] = "object"
    elif case == "other env":
        shutil.copytree(demos, d)
        info = json.loads((d / "meta/info.json").read_text())
        info["vla_sct"]["env"] = "libero"
        (d / "meta/info.json").write_text(json.dumps(info))
    out = tmp_path / "run"
    assert eval_main([*argv, "--memory-demos", str(d), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert message.format(d=d) in err[-1] and "Traceback" not in "\n".join(err)
    assert not out.exists()  # the run stopped before writing anything: no empty --out is left
