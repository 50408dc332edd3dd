"""Expert rollouts for `vla-sct collect`, in this process or in `workers` spawned processes.

A LIBERO step with both cameras costs ~120 ms here, almost all of it the renderer (the scene's meshes,
not the pixel count: 64x64 renders cost the same), so collection is bound by one core per episode;
W workers run W episodes at once. Results come back in job order, so the dataset's episode order does
not depend on which worker finished first.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass


@dataclass(frozen=True)
class RolloutSetup:
    """What every worker builds once: the env and the expert of one suite."""

    env: str
    suite: str
    render_size: int
    image_size: int

    def __post_init__(self) -> None:
        if self.render_size < 1 or self.image_size < 1:
            raise ValueError(
                f"render and image sizes must be >= 1, got {self.render_size}, {self.image_size}"
            )


@dataclass(frozen=True)
class RolloutJob:
    task_id: int
    init_state: int
    seed: int


_WORKER: dict = {}  # this worker process's env, expert and tasks (set by `_init`)


def _build(setup: RolloutSetup, env=None) -> dict:
    from sct_core.data.expert_rollout import expert_policy
    from sct_core.data.schema import CAMERAS
    from sct_core.envs.factory import make_env
    from sct_core.policies.scripted import ScriptedPolicyConfig

    if env is None:
        env = make_env(setup.env, setup.suite, image_size=setup.render_size, cameras=CAMERAS)
    policy = expert_policy(setup.env, env.action_spec, ScriptedPolicyConfig.expert())
    tasks = {t.task_id: t for t in env.tasks()}
    return {"env": env, "policy": policy, "tasks": tasks, "image_size": setup.image_size}


def _init(setup: RolloutSetup, parent_pid: int) -> None:
    from sct_core.evaluation.backends import start_worker

    start_worker(parent_pid)
    _WORKER.update(_build(setup))


def _run(job: RolloutJob) -> dict | None:
    from sct_core.data import expert_rollout  # the module's attribute: tests replace it

    w = _WORKER
    task = w["tasks"][job.task_id]
    return expert_rollout.rollout(w["env"], w["policy"], task, job.init_state, job.seed, w["image_size"])


def rollouts(
    setup: RolloutSetup, jobs: Sequence[RolloutJob], workers: int, env
) -> Iterator[tuple[RolloutJob, dict | None]]:
    """(job, episode or None if the expert failed), in the order of `jobs`; with one worker they run
    here, in `env` (the caller's, left open)."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if workers == 1 or len(jobs) <= 1:
        _WORKER.update(_build(setup, env))
        try:
            for job in jobs:
                yield job, _run(job)
        finally:
            _WORKER.clear()  # the env stays the caller's to close
        return
    from sct_core.evaluation.backends import share_cores

    share_cores(workers)
    pool = ProcessPoolExecutor(
        max_workers=workers,
        mp_context=multiprocessing.get_context("spawn"),  # no MuJoCo/EGL state is forked
        initializer=_init,
        initargs=(setup, os.getpid()),
    )
    try:
        futures = [pool.submit(_run, job) for job in jobs]
        for job, fut in zip(jobs, futures, strict=True):
            yield job, fut.result()
        pool.shutdown(wait=True)
    finally:  # stopped early: do not wait for the episodes still running (their workers end with us)
        pool.shutdown(wait=False, cancel_futures=True)
