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

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import tyro

from sct_core.process_env import configure_process

if TYPE_CHECKING:
    import numpy as np

    from sct_core.runner import Episode
    from sct_core.stack import RunSpec
    from sct_core.termination import Preprocess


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
        import numpy as np

        self.frames = []
        initial = getattr(meta, "initial", None)
        self.reset = None if initial is None else self.prep(initial.images[self.camera]).astype(np.float16)

    def on_step(self, record) -> None:
        import numpy as np

        self.frames.append(self.prep(record.images[self.camera]).astype(np.float16))

    def on_episode_end(self, result) -> None:
        pass


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported
    args = tyro.cli(Args)
    from sct_core.config import SCTConfig
    from sct_core.stack import RunSpec

    args.out.mkdir(parents=True, exist_ok=True)
    for suite in args.suites:
        spec = RunSpec(suite=suite, image_size=args.image_size, cameras=("agentview",), record="none")
        if args.quality:
            sct = dataclasses.replace(SCTConfig(), tau=1.0)
            _quality_run(spec.replace(modules="ab", protocol="self-stop", sct=sct), args)
        else:
            _study_run(spec.replace(modules="c"), args)


def _study_run(spec: RunSpec, args: Args) -> None:
    """Per task: warm-up episodes fill a memory, then self-stop episodes with tau 1.0 against it;
    traces, frames and reset frames of the suite written to `<suite>.parquet` / `<suite>.npz`."""
    import numpy as np

    from sct_core.evaluation.traces import TraceRecorder, write_traces
    from sct_core.memory import ExperienceMemory
    from sct_core.stack import build_stack
    from sct_core.termination import Preprocess

    t0 = time.perf_counter()
    base = spec.controller_config()
    prep = Preprocess(base.termination_size, base.termination_grayscale)
    rec = TraceRecorder()
    store: dict[str, list] = {k: [] for k in ("kind", "task", "init", "step", "goal", "frame")}
    resets: dict[str, list] = {"task": [], "frame": []}
    with build_stack(spec) as stack:
        for task in stack.tasks():
            memory = ExperienceMemory()
            for init in (49, 48):
                frames = Frames(base.termination_camera, prep)
                ctrl = stack.new_controller(base, ExperienceMemory())
                ep = stack.episode(task.task_id, init, init, controller=ctrl, observers=[frames])
                ep.run()
                memory.merge(ep.memory_delta())
                _keep(store, "warmup", task.task_id, init, ep, frames)
                if frames.reset is not None:
                    resets["task"].append(task.task_id)
                    resets["frame"].append(frames.reset)
            ctrl_cfg = dataclasses.replace(base, tau=1.0)
            for init in range(args.episodes_per_task):
                frames = Frames(base.termination_camera, prep)
                ctrl = stack.new_controller(ctrl_cfg, memory)
                ep = stack.episode(
                    task.task_id, init, init, controller=ctrl, protocol="self-stop", observers=[rec, frames]
                )
                ep.run()
                _keep(store, "eval", task.task_id, init, ep, frames)
            print(f"{spec.suite} task {task.task_id} done ({time.perf_counter() - t0:.0f} s)", flush=True)
    write_traces(args.out / f"{spec.suite}.parquet", rec.episodes)
    np.savez(
        args.out / f"{spec.suite}.npz",
        **{k: np.asarray(v) for k, v in store.items()},
        reset_task=np.asarray(resets["task"]),
        reset_frame=np.asarray(resets["frame"]),
    )


def _quality_run(spec: RunSpec, args: Args) -> None:
    from sct_core.evaluation.traces import TraceRecorder, write_traces
    from sct_core.memory import ExperienceMemory
    from sct_core.stack import build_stack

    rec = TraceRecorder()
    with build_stack(spec) as stack:
        for task in stack.tasks():
            for init in range(args.episodes_per_task):
                ctrl = stack.new_controller(spec.controller_config(), ExperienceMemory())
                stack.episode(task.task_id, init, init, controller=ctrl, observers=[rec]).run()
    write_traces(args.out / f"{spec.suite}-ab.parquet", rec.episodes)
    print(f"{spec.suite}: {len(rec.episodes)} quality episodes", flush=True)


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
