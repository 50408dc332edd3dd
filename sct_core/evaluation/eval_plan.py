"""What an eval runs, decided before the first episode: the tasks per suite, each row's episode
jobs (interleaved so every round spans the tasks), the warm-up's initial states, the settings that
define the results (run.json), and the set-up checks that fail in one line before anything runs."""

from __future__ import annotations

import json
import sys
from dataclasses import asdict
from pathlib import Path

from sct_core.atomic import atomic_write_text
from sct_core.config import SCTConfig, config_to_dict
from sct_core.demo_memory import TrailRule, build_demo_memory, check_demo_folders, demo_folders, memory_sha256
from sct_core.envs.base import TaskSpec
from sct_core.episode_memory import ALL_PARTS, NO_PARTS, MemoryParts
from sct_core.evaluation.eval_config import EvalConfig
from sct_core.evaluation.jobs import STATES_DIR, EpisodeJob, close_stacks, stack_for
from sct_core.features import features_for
from sct_core.memory import ExperienceMemory
from sct_core.policies.http_transport import RemotePolicyError
from sct_core.preflight import (
    SetupError,
    check_cameras,
    check_memory,
    check_policy_server,
    check_window,
    check_writable,
)
from sct_core.records import episode_seed
from sct_core.stack import suite_tasks
from sct_core.warmup import bare_config, warmup_states

# --memory-demos' memory and provenance, kept in the output folder so that a resume reuses them
DEMO_MEMORY_FILE, DEMO_PROVENANCE_FILE = "demo_memory.npz", "demo_memory.json"


def tasks_of(cfg: EvalConfig) -> list[tuple[str, list[TaskSpec]]]:
    """(suite, selected tasks) per suite; an env is built only to read the task lists."""
    per_suite = []
    for suite in cfg.run.suites():
        all_tasks = suite_tasks(cfg.run.env, suite)
        tasks = [t for t in all_tasks if not cfg.tasks or t.task_id in cfg.tasks]
        if not tasks:
            known = ", ".join(str(t.task_id) for t in all_tasks)
            raise ValueError(f"--tasks {list(cfg.tasks)} selects no task of suite {suite!r} (has {known})")
        per_suite.append((suite, tasks))
    return per_suite


def jobs_of(
    cfg: EvalConfig,
    per_suite,
    row: str,
    modules: str,
    sct: SCTConfig,
    protocol: str,
    inits_of,
    record: str,
    trace_dir: Path | None = None,
) -> list[EpisodeJob]:
    """One row's episodes, interleaved (init state, suite, task) so every round spans the tasks."""
    specs = []
    depth = max(len(inits_of(t)) for _, tasks in per_suite for t in tasks)
    for k in range(depth):
        for suite, tasks in per_suite:
            for task in tasks:
                inits = inits_of(task)
                if k < len(inits):
                    specs.append((suite, task.task_id, inits[k]))
    if cfg.run.env == "libero":  # a LIBERO env rebuilds its scene (5-8 s, ~1 GB) on every task switch
        specs.sort(key=lambda spec: (spec[0], spec[1]))  # stable: init-state order within a task
    base = cfg.run.replace(modules=modules, sct=sct, protocol=protocol, record=record)
    run_of = {suite: base.replace(suite=suite) for suite, _ in per_suite}
    return [
        EpisodeJob(
            row=row,
            index=i,
            spec=run_of[s],
            task_id=t,
            init_state=n,
            seed=episode_seed(s, t, n, cfg.base_seed),
            trace_dir=None if trace_dir is None else str(trace_dir),
            states_dir=None if trace_dir is None else str(cfg.out / STATES_DIR),
            counterfactual=cfg.counterfactual and modules != "none",
            memory=kept_parts(cfg, row, run_of[s]),
        )
        for i, (s, t, n) in enumerate(specs)
    ]


def kept_parts(cfg: EvalConfig, row: str, spec) -> MemoryParts:
    """What of a success's memory delta the row merges: all of it for the warm-up (every row
    starts from its memory, even a frozen one) and for --save-memory (the file is the whole
    memory); nothing under --frozen-memory; otherwise what the row's own modules read."""
    if row == "warmup" or cfg.save_memory:
        return ALL_PARTS
    return NO_PARTS if cfg.frozen_memory else MemoryParts.read_by(spec.controller_config())


def eval_inits(cfg: EvalConfig):
    def inits(task):
        if cfg.episodes_per_task + cfg.run.warmup_episodes > task.num_init_states:
            raise ValueError(
                f"--episodes-per-task {cfg.episodes_per_task} + --warmup-episodes {cfg.run.warmup_episodes} "
                f"exceeds the {task.num_init_states} initial states of {task.suite}/{task.task_id}"
            )
        if cfg.states().stop > task.num_init_states:
            raise ValueError(
                f"--first-state {cfg.first_state} + --episodes-per-task {cfg.episodes_per_task} "
                f"exceeds the {task.num_init_states} initial states of {task.suite}/{task.task_id}"
            )
        return list(cfg.states())

    return inits


def warmup_inits(cfg: EvalConfig):
    # sct_core.warmup's rule: from the last stored state down, disjoint from the evaluated ones
    return lambda task: warmup_states(task, cfg.run.warmup_episodes, exclude=cfg.states())


def copy_memory(memory: ExperienceMemory) -> ExperienceMemory:
    out = ExperienceMemory(memory.capacity_steps_per_task, memory.capacity_images_per_task)
    out.merge(memory)
    return out


# Fields that only change how fast or where results are produced, not what they are.
_NOT_DEFINING = (
    "workers",
    "backend",
    "ray_address",
    "out",
    "record",
    "record_dir",
    "record_codec",
    "save_memory",
    "keep_errors",
    "episode_timeout_s",
    "fail_fast",
    "sct",
    "run",
    "cameras",
    "memory_demos",  # the folders go in as their provenance (`with_demos`)
)


def run_settings(
    cfg: EvalConfig, rows: list[tuple[str, str, SCTConfig, dict]], demos: dict | None = None
) -> dict:
    """What defines the results (run.json); `demos`: --memory-demos' provenance (`with_demos`)."""
    own = {**vars(cfg.run), **vars(cfg)}
    # a permission, not a setting of the results (and earlier run.json files lack it)
    own["policy"] = {k: v for k, v in vars(cfg.run.policy).items() if k != "trust_remote_code"}
    own = {k: (str(v) if isinstance(v, Path) else v) for k, v in own.items() if k not in _NOT_DEFINING}
    own["policy"] = {k: (str(v) if isinstance(v, Path) else v) for k, v in own["policy"].items()}
    if demos is not None:  # absent otherwise, so that runs from before resume unchanged
        own["memory_demos"] = demos
    return {**own, "rows": [[name, config_to_dict(sct), extra] for name, _, sct, extra in rows]}


def check_setup(cfg: EvalConfig, rows, per_suite, memory: ExperienceMemory) -> None:
    """Before the first episode (`SetupError` with one line): the policy server answers, the
    --save-memory folder is writable, and per suite the stack builds (here, once: the in-process
    backend reuses it), the SCT cameras are rendered, the window fits the step limits and the
    memory matches the features and images of every row."""
    run = cfg.run
    if run.policy.entry.needs_url:
        check_policy_server(run.policy.url)
    if cfg.save_memory:
        check_writable(cfg.save_memory, "--save-memory")
    image_shape = (run.image_size, run.image_size, 3)
    for suite, tasks in per_suite:
        stack = _setup_stack(run, suite)
        check_prefetch_with_server(stack, tasks[0])
        for _, _, sct, _ in rows:
            check_cameras(stack.env.camera_names, sct)
            check_window(sct, tasks, run.max_steps)
            check_memory(memory, run.memory, features_for(stack.policy, sct).dim, image_shape)
    if cfg.workers > 1 or cfg.backend == "ray":
        close_stacks()  # the workers build their own


def check_prefetch_with_server(stack, task) -> None:
    """A policy whose prefetch only its server's answer can check (`OftPolicy.check_prefetch_with`)
    is asked once, from the first observation of `task`, or `SetupError` in one line."""
    probe = getattr(stack.policy, "check_prefetch_with", None)
    if not callable(probe):
        return
    try:
        probe(stack.env.reset(task.task_id, 0))
    except (ValueError, RemotePolicyError) as exc:  # the queue's rule, or the server's answer
        raise SetupError(str(exc)) from None


def _setup_stack(run, suite: str):
    """The main process's stack of `suite` (bare), or `SetupError` in one line."""
    try:
        return stack_for(run.replace(suite=suite, modules="none"))
    except Exception as exc:  # noqa: BLE001 - whatever breaks the set-up, say it once, here
        raise SetupError(f"cannot set up the run (suite {suite}): {type(exc).__name__}: {exc}") from None


def with_demos(cfg: EvalConfig, per_suite, memory: ExperienceMemory) -> tuple[ExperienceMemory, dict | None]:
    """`memory` with the demos of --memory-demos added (`sct_core.demo_memory`: replayed in this
    run's env, v from its own feature extractor, the warm-up's memory rule), and their provenance
    for run.json (None without the flag). Built once per output folder: a resume with the same
    folders (same content hashes), tasks and settings loads it from there."""
    if not cfg.memory_demos:
        return memory, None
    run = cfg.run
    folders = demo_folders(cfg.memory_demos)
    suites = [suite for suite, _ in per_suite]
    check_demo_folders(folders, run.env, suites)
    missing = [s for s in suites if s not in {f.suite for f in folders}]
    if missing:
        print(f"--memory-demos: no demos of suite {', '.join(missing)} (warm-up only there)", file=sys.stderr)
    sct = bare_config(run.sct)
    rule = TrailRule.of(sct)
    tasks = dict(per_suite)
    key = json.loads(
        json.dumps(
            {
                "folders": [[str(f.path), f.source_sha256()] for f in folders],
                "tasks": [t.key for _, ts in per_suite for t in ts],
                "rule": asdict(rule),
                "env": [run.env, run.image_size, run.render_quality, list(run.env_cameras())],
                "features": [sct.feature_camera, sct.feature_size, sct.feature_grayscale],
                "policy": {k: str(v) for k, v in vars(run.policy).items() if k != "trust_remote_code"},
            }
        )
    )
    built = _cached_demos(cfg.out, key)
    if built is None:
        from tqdm import tqdm

        bar = tqdm(desc="demo memory", unit="demo", dynamic_ncols=True)

        def replayer(suite: str):
            stack = _setup_stack(run, suite)
            return stack.env, features_for(stack.policy, sct), tasks[suite]

        try:
            demos, provenance = build_demo_memory(folders, replayer, rule, on_demo=lambda _: bar.update(1))
        finally:
            bar.close()
        provenance["memory_sha256"] = memory_sha256(demos)
        cfg.out.mkdir(parents=True, exist_ok=True)
        demos.save(cfg.out / DEMO_MEMORY_FILE)
        atomic_write_text(
            cfg.out / DEMO_PROVENANCE_FILE, json.dumps({"key": key, "provenance": provenance}, indent=2)
        )
        built, how = (demos, provenance), "built"
    else:
        how = f"loaded from {cfg.out / DEMO_MEMORY_FILE}"
    demos, provenance = built
    keys = demos.tasks()
    pairs, images = sum(demos.num_steps(k) for k in keys), sum(demos.num_images(k) for k in keys)
    print(
        f"--memory-demos: {pairs} pairs and {images} success images over {len(keys)} tasks ({how})",
        file=sys.stderr,
    )
    out = copy_memory(memory)
    out.merge(demos)
    return out, provenance


def _cached_demos(out: Path, key: dict) -> tuple[ExperienceMemory, dict] | None:
    """The demo memory a run in `out` built with the same `key`, or None."""
    meta, npz = out / DEMO_PROVENANCE_FILE, out / DEMO_MEMORY_FILE
    if not (meta.is_file() and npz.is_file()):
        return None
    try:
        saved = json.loads(meta.read_text())
        memory = ExperienceMemory.load(npz)
    except (OSError, ValueError):  # torn or damaged: build it again
        return None
    if saved.get("key") != key or memory_sha256(memory) != saved["provenance"].get("memory_sha256"):
        return None
    return memory, saved["provenance"]
