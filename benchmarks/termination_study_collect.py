"""Collect what the termination-method study (`benchmarks/termination_methods.py`) reads: per
suite, task-wise warm-up memories and self-stop traces with tau 1.0 plus every step's termination
camera frame, preprocessed as the detector does (64x64 luma, INTER_AREA), stored as float16.

    .venv/bin/python benchmarks/termination_study_collect.py --out results/termination-study

Per task: 2 bare-policy first-success warm-up episodes on init states 49 and 48 (their success
images form the memory, their frames give the near-success negatives and the reset view), then
self-stop episodes with modules c and tau 1.0 (nothing stops) on init states 0..N-1 against that
frozen memory. One `<suite>.npz` and one `<suite>.parquet` (traces) per suite.

    .venv/bin/python benchmarks/termination_study_collect.py --quality --image-size 96 \
        --episodes-per-task 5 --out results/quality-study

writes quality-threshold traces instead (`--quality`).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import dataclasses  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import tyro  # noqa: E402

from sct_core.config import SCTConfig, with_modules  # noqa: E402
from sct_core.controller import SCTController  # noqa: E402
from sct_core.envs.tabletop import TabletopEnv  # noqa: E402
from sct_core.evaluation.traces import TraceRecorder, write_traces  # noqa: E402
from sct_core.features import features_for  # noqa: E402
from sct_core.memory import ExperienceMemory  # noqa: E402
from sct_core.policies.factory import make_policy  # noqa: E402
from sct_core.runner import Episode  # noqa: E402
from sct_core.termination import Preprocess  # noqa: E402


@dataclass(frozen=True)
class Args:
    out: Path = Path("results/termination-study")
    suites: tuple[str, ...] = ("spatial", "object", "goal", "long")
    episodes_per_task: int = 3
    image_size: int = 224
    quality: bool = False
    """instead: quality-threshold traces (modules ab, empty memory: the gate opens, nothing is
    perturbed), `<suite>-ab.parquet` only, no warm-up and no frames"""


class Frames:
    """Observer keeping every step's preprocessed termination frame (and the reset frame)."""

    def __init__(self, camera: str, prep: Preprocess) -> None:
        self.camera, self.prep = camera, prep
        self.frames: list[np.ndarray] = []
        self.reset: np.ndarray | None = None

    def on_episode_start(self, meta, *args) -> None:
        self.frames = []
        initial = getattr(meta, "initial", None)
        self.reset = None if initial is None else self.prep(initial.images[self.camera]).astype(np.float16)

    def on_step(self, record) -> None:
        self.frames.append(self.prep(record.images[self.camera]).astype(np.float16))

    def on_episode_end(self, result) -> None:
        pass


def main() -> None:
    args = tyro.cli(Args)
    args.out.mkdir(parents=True, exist_ok=True)
    base = with_modules(SCTConfig(), "c")
    prep = Preprocess(base.termination_size, base.termination_grayscale)
    for suite in args.suites:
        if args.quality:
            _quality_run(suite, args)
            continue
        t0 = time.perf_counter()
        env = TabletopEnv(suite, image_size=args.image_size, cameras=("agentview",))
        pol = make_policy("scripted", env.action_spec)
        rec = TraceRecorder()
        store: dict[str, list] = {k: [] for k in ("kind", "task", "init", "step", "goal", "frame")}
        resets: dict[str, list] = {"task": [], "frame": []}
        for task in env.tasks():
            memory = ExperienceMemory()
            for init in (49, 48):
                frames = Frames(base.termination_camera, prep)
                ctrl = SCTController(base, ExperienceMemory(), features_for(pol, base), env.action_spec)
                ep = Episode(env, pol, ctrl, task.task_id, init, seed=init, observers=[frames])
                ep.run()
                memory.merge(ep.memory_delta())
                _keep(store, "warmup", task.task_id, init, ep, frames)
                if frames.reset is not None:
                    resets["task"].append(task.task_id)
                    resets["frame"].append(frames.reset)
            cfg = dataclasses.replace(base, tau=1.0)
            for init in range(args.episodes_per_task):
                frames = Frames(base.termination_camera, prep)
                ctrl = SCTController(cfg, memory, features_for(pol, cfg), env.action_spec)
                ep = Episode(
                    env,
                    pol,
                    ctrl,
                    task.task_id,
                    init,
                    seed=init,
                    protocol="self-stop",
                    observers=[rec, frames],
                )
                ep.run()
                _keep(store, "eval", task.task_id, init, ep, frames)
            print(f"{suite} task {task.task_id} done ({time.perf_counter() - t0:.0f} s)", flush=True)
        write_traces(args.out / f"{suite}.parquet", rec.episodes)
        np.savez(
            args.out / f"{suite}.npz",
            **{k: np.asarray(v) for k, v in store.items()},
            reset_task=np.asarray(resets["task"]),
            reset_frame=np.asarray(resets["frame"]),
        )
        env.close()


def _quality_run(suite: str, args: Args) -> None:
    env = TabletopEnv(suite, image_size=args.image_size, cameras=("agentview",))
    pol = make_policy("scripted", env.action_spec)
    cfg = dataclasses.replace(with_modules(SCTConfig(), "ab"), tau=1.0)
    rec = TraceRecorder()
    for task in env.tasks():
        for init in range(args.episodes_per_task):
            ctrl = SCTController(cfg, ExperienceMemory(), features_for(pol, cfg), env.action_spec)
            Episode(
                env, pol, ctrl, task.task_id, init, seed=init, protocol="self-stop", observers=[rec]
            ).run()
    write_traces(args.out / f"{suite}-ab.parquet", rec.episodes)
    print(f"{suite}: {len(rec.episodes)} quality episodes", flush=True)
    env.close()


def _keep(store: dict, kind: str, task: int, init: int, ep: Episode, frames: Frames) -> None:
    for rec, frame in zip(ep.records, frames.frames, strict=True):
        store["kind"].append(kind)
        store["task"].append(task)
        store["init"].append(init)
        store["step"].append(rec.step)
        store["goal"].append(rec.goal_holds)
        store["frame"].append(frame)


if __name__ == "__main__":
    main()
