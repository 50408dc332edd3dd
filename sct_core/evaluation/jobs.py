"""One episode as a job a worker runs (`EpisodeJob`, `run_job`), with the per-process caches that
let a worker build each stack once and keep one controller per task."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

from sct_core.config import SCTConfig
from sct_core.controller import SCTController
from sct_core.episode_memory import ALL_PARTS, NO_PARTS, MemoryParts
from sct_core.episode_results import describe_error, episode_result, with_error
from sct_core.episode_states import StateLog
from sct_core.evaluation.counterfactual import run_with_branch
from sct_core.evaluation.traces import TraceRecorder
from sct_core.memory import ExperienceMemory
from sct_core.records import EpisodeResult, episode_id, task_key
from sct_core.stack import RunSpec, Stack, build_recorder, build_stack

STATES_DIR = "states"  # OUT/states/<episode id>.states.npz: each episode's recorded states


@dataclass(frozen=True)
class EpisodeJob:
    """Everything a worker needs to run one episode (plain values: it crosses process borders)."""

    row: str  # the table row it belongs to ("none", "all", "quality_threshold=0.75", "warmup")
    index: int  # position in the row's episode order (fixes the merge order)
    spec: RunSpec  # one suite, the row's SCT settings and modules, protocol, recording
    task_id: int
    init_state: int
    seed: int
    trace_dir: str | None = None  # per-step traces go to <trace_dir>/<episode id>.parquet
    states_dir: str | None = None  # recorded states go to <states_dir>/<episode id>.states.npz
    counterfactual: bool = False  # also run the modules-off branch (evaluation/counterfactual.py)
    memory: MemoryParts = ALL_PARTS  # what of a success's memory delta the run merges (eval_plan)

    @property
    def task_key(self) -> str:
        return task_key(self.spec.suite, self.task_id)

    @property
    def episode_id(self) -> str:
        s = self.spec
        return episode_id(s.env, s.suite, self.task_id, self.init_state, self.row, s.protocol, self.seed)


# Per-process caches: a worker builds each stack (env renderer ~0.3 s, policy) once, and keeps one
# controller per task so that its termination detector survives while the success images do not
# change (`SCTController.set_memory`).
_STACKS: dict[RunSpec, Stack] = {}
_CONTROLLERS: dict[tuple, SCTController] = {}


def stack_key(spec: RunSpec) -> RunSpec:
    """The part of a spec that env and policy depend on (SCT settings, protocol and recording
    change per job, not the stack)."""
    return spec.replace(
        sct=SCTConfig(),
        modules="none",
        protocol="first-success",
        record="none",
        max_steps=None,
        episode_timeout_s=None,
    )


def stack_for(spec: RunSpec) -> Stack:
    """This process's stack for `spec`, built on first use."""
    key = stack_key(spec)
    if key not in _STACKS:
        _STACKS[key] = build_stack(key)
    return _STACKS[key]


def close_stacks() -> None:
    """Close and forget this process's stacks (the main process after its set-up check)."""
    for stack in _STACKS.values():
        stack.close()
    _STACKS.clear()
    _CONTROLLERS.clear()


def controller_for(job: EpisodeJob, stack: Stack, memory: ExperienceMemory) -> SCTController:
    cfg = job.spec.controller_config()
    features = (cfg.feature_camera, cfg.feature_size, cfg.feature_grayscale)  # fixed per controller
    key = (stack_key(job.spec), job.task_key, features)
    controller = _CONTROLLERS.get(key)
    if controller is None:
        controller = _CONTROLLERS[key] = stack.new_controller(cfg, memory)
    controller.update_config(cfg)
    controller.set_memory(memory)
    return controller


def run_job(job: EpisodeJob, memory: ExperienceMemory) -> tuple[EpisodeResult, ExperienceMemory]:
    """Run one episode in this process. Never raises: set-up failures become outcome "error"."""
    try:
        stack = stack_for(job.spec)
        recorder = build_recorder(job.spec)
        traces = TraceRecorder() if job.trace_dir else None
        states = StateLog(job.states_dir) if job.states_dir else None
        episode = stack.episode(
            job.task_id,
            job.init_state,
            job.seed,
            controller=controller_for(job, stack, memory),
            observers=[o for o in (recorder, traces, states) if o is not None],
            protocol=job.spec.protocol,
            episode_id=job.episode_id,
            max_steps=job.spec.max_steps,
            timeout_s=job.spec.episode_timeout_s,
            meta_extra={"row": job.row},
        )
    except Exception as exc:  # noqa: BLE001 - a broken set-up is one failed episode, not a dead run
        return setup_error(job, f"setup: {type(exc).__name__}: {exc}"), ExperienceMemory()
    result = run_with_branch(episode) if job.counterfactual else episode.run()
    if traces is not None and traces.episodes:
        traces.write(Path(job.trace_dir) / f"{job.episode_id}.parquet")
    if states is not None and states.written is not None:
        path, sha = states.written
        result = dataclasses.replace(result, states={"file": f"{STATES_DIR}/{path.name}", "sha256": sha})
    return episode_delta(episode, result, job.memory)


def episode_delta(
    episode, result: EpisodeResult, parts: MemoryParts
) -> tuple[EpisodeResult, ExperienceMemory]:
    """The episode's memory delta, computed now (the features of a success's steps are drawn here,
    from their own states, since v is computed on demand): only the `parts` the run keeps, and a
    failure computing it makes the episode an error, as one at its step would."""
    if parts == NO_PARTS or result.outcome != "success":
        return result, ExperienceMemory()
    try:
        return result, episode.memory_delta(parts)
    except Exception as exc:  # noqa: BLE001 - one broken episode never kills the run
        return with_error(result, describe_error(exc, "memory")), ExperienceMemory()


def setup_error(job: EpisodeJob, message: str) -> EpisodeResult:
    s = job.spec
    config = s.controller_config()
    return episode_result(
        job.episode_id,
        s.env,
        s.suite,
        job.task_id,
        job.init_state,
        job.seed,
        s.protocol,
        config,
        outcome="error",
        error=message,
    )


def task_subset(memory: ExperienceMemory, key: str) -> ExperienceMemory:
    """Only what an episode of task `key` can use (keeps what is shipped to workers small)."""
    sub = ExperienceMemory(memory.capacity_steps_per_task, memory.capacity_images_per_task)
    sub.extend(key, memory.features(key), memory.actions(key))
    sub.add_images(key, memory.success_images(key))
    return sub
