"""`vla-sct collect`: expert demonstrations (embedded benchmark or real LIBERO), or LIBERO's published
HDF5 demonstrations (`--from-hdf5`, `sct_core.data.libero_hdf5`), written as a LeRobotDataset v3.0.

The scripted stand-in with its `expert` preset (every failure knob at zero) runs each (task, init
state); an episode ends at the first step at which the goal holds (LIBERO's first-success protocol,
no post-success steps) and only successful episodes are written. The layout is in
`sct_core.data.schema`; LeRobot's `LeRobotDataset(repo_id, root=DIR)` loads it. Collection is
resumable: every `episodes_per_file` successes are committed as one file of each kind; a rerun
skips the (task, state) pairs already committed or listed in `meta/failed_attempts.jsonl`, and
refuses another suite, image size or codec.

Init-state split (both envs): states 10-49 of each task are for training, 0-9 are held out, which is
where `vla-sct eval` starts (`--first-state 0`). On LIBERO collection refuses held-out states.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Literal

import tyro
from tqdm import tqdm

from sct_core.data.expert_rollout import expert_policy, rollout  # noqa: F401 (the collect API)
from sct_core.data.schema import CAMERAS, FAILED_PATH, INFO_PATH, OLD_FORMAT, DatasetError
from sct_core.data.writing import open_writer


@dataclass
class CollectArgs:
    """Options of `vla-sct collect`."""

    out: Path
    """dataset folder (created; an existing one of the same suite and sizes is resumed)"""
    env: Literal["embedded", "libero"] = "embedded"
    """where the scripted expert plays: the embedded benchmark or real LIBERO scenes"""
    suite: str | None = None
    """spatial | object | goal | long (LIBERO also libero_spatial, ...); default spatial, and with
    --from-hdf5 the LIBERO suite that holds the files' tasks"""
    from_hdf5: tuple[Path, ...] = ()
    """convert these LIBERO demo files (`<task>_demo.hdf5`, robomimic layout) instead of running the
    expert (then --env, --init-states, --tasks and --render-size do not apply)"""
    init_states: str = "10-49"
    """inclusive range A-B of initial states per task: the training split (0-9 are held out for eval;
    on LIBERO they are refused)"""
    tasks: str | None = None
    """inclusive range A-B of task ids (None: every task of the suite)"""
    image_size: int = 64
    """stored image side: what the model sees (the processor's resize target)"""
    render_size: int = 224
    """render side: as in `vla-sct app` / `eval`, so the stored images match what the policy gets there"""
    seed: int = 0
    """base seed of the per-episode policy seeds (`sct_core.runner.episode_seed`)"""
    vcodec: Literal["h264", "libsvtav1"] = "h264"
    """camera video codec: h264 = H.264 4:4:4 CRF 0 (x264 lossless; decoded frames within 2/255 of the
    rendered ones), libsvtav1 = AV1 4:2:0 with LeRobot's own settings (smaller, lossy)"""
    episodes_per_file: int = 50
    """successful episodes per commit (one data, episodes and video file each): a killed collection
    loses at most this many"""
    workers: int = 1
    """episodes run at once, each in its own process (one per core: a LIBERO episode is bound by its
    renderer on one core)"""


def parse_range(text: str, name: str) -> range:
    """'10-49' -> range(10, 50); '3' -> range(3, 4)."""
    try:
        a, _, b = str(text).partition("-")
        lo, hi = int(a), int(b or a)
    except ValueError as exc:
        raise ValueError(f"{name} must be a range A-B of integers, got {text!r}") from exc
    if lo < 0 or hi < lo:
        raise ValueError(f"{name} must be A-B with 0 <= A <= B, got {text!r}")
    return range(lo, hi + 1)


HELD_OUT_STATES = range(0, 10)  # per task, for evaluation: never collected on LIBERO


def _vla_sct_info(args: CollectArgs, tasks) -> dict:
    """vla-sct's own entry of `meta/info.json` (what `vla-sct train` and a resume check read)."""
    return {
        "suite": tasks[0].suite if args.env == "libero" else args.suite,
        "env": args.env,
        "policy": "scripted:expert",
        "image_size": args.image_size,
        "render_size": args.render_size,
        "cameras": list(CAMERAS),
        "vcodec": args.vcodec,
        "max_steps": {str(t.task_id): t.max_steps for t in tasks},
    }


def check_resume(out: Path, vla_sct: dict) -> None:
    """Refuse to add to `out` when it holds another suite, size or codec, or the layout before v3.0."""
    path = out / INFO_PATH
    if not path.is_file():
        return
    info = json.loads(path.read_text())
    if info.get("format") == OLD_FORMAT:
        raise DatasetError(
            f"{out} holds the layout before LeRobotDataset v3.0; convert it first with "
            f"`python -m sct_core.data.convert {out}` (or choose another --out)"
        )
    old = info.get("vla_sct", {})
    for key in ("env", "suite", "image_size", "render_size", "cameras", "vcodec"):
        if old.get(key, "embedded" if key == "env" else None) != vla_sct[key]:
            raise DatasetError(
                f"{out} holds {key}={old.get(key)!r}, this collection has {key}={vla_sct[key]!r}; "
                "one dataset holds one suite at one image size: choose another --out"
            )


def append_failure(out: Path, line: dict) -> None:
    with open(out / FAILED_PATH, "a") as f:
        f.write(json.dumps(line) + "\n")
        f.flush()
        os.fsync(f.fileno())


def collect(args: CollectArgs) -> Path:
    """Collect (or resume) the dataset `args.out`; returns its folder."""
    from sct_core.data.collect_pool import RolloutJob, RolloutSetup, rollouts
    from sct_core.envs.factory import make_env
    from sct_core.evaluation.interruption import on_signals
    from sct_core.records import episode_seed

    args = replace(args, suite=args.suite or "spatial")
    states = parse_range(args.init_states, "init_states")
    held = [s for s in states if s in HELD_OUT_STATES]
    if args.env == "libero" and held:
        raise ValueError(
            f"init states {held[0]}-{held[-1]} are LIBERO's held-out split (0-9, for `vla-sct eval`); "
            "collect from 10-49"
        )
    env = make_env(args.env, args.suite, image_size=args.render_size, cameras=CAMERAS)
    try:
        tasks = env.tasks()
        if args.tasks is not None:
            wanted = set(parse_range(args.tasks, "tasks"))
            tasks = [t for t in tasks if t.task_id in wanted]
        if not tasks or states.stop > tasks[0].num_init_states:
            n_tasks, n_states = len(env.tasks()), env.tasks()[0].num_init_states
            raise ValueError(
                f"suite {args.suite!r} has tasks 0-{n_tasks - 1} and init states 0-{n_states - 1}; "
                f"got tasks={args.tasks!r} init_states={args.init_states!r}"
            )
        out = Path(args.out)
        vla_sct = _vla_sct_info(args, env.tasks())
        check_resume(out, vla_sct)
        writer = open_writer(out, vla_sct, env.tasks(), round(1.0 / env.action_spec.control_dt))
        done = done_pairs(out, writer.committed)
        jobs = [(t, s) for t in tasks for s in states if (t.task_id, s) not in done]
        setup = RolloutSetup(args.env, args.suite, args.render_size, args.image_size)
        seeds = [episode_seed(args.suite, t.task_id, s, args.seed) for t, s in jobs]
        todo = [RolloutJob(t.task_id, s, seed) for (t, s), seed in zip(jobs, seeds, strict=True)]
        n_ok = 0
        try:
            bar = tqdm(total=len(todo), desc=f"collect {args.suite}", unit="episode")
            with on_signals():  # SIGTERM, like Ctrl-C, keeps the finished episodes
                for job, episode in rollouts(setup, todo, args.workers, env):
                    bar.update()
                    extra = {"task_index": job.task_id, "init_state": job.init_state, "seed": job.seed}
                    if episode is None:
                        append_failure(out, extra)
                        continue
                    writer.add_episode(
                        episode["images"], episode["state"], episode["action"], job.task_id, extra
                    )
                    n_ok += 1
                    bar.set_postfix(ok=n_ok)
                    if len(writer.pending.episodes) >= args.episodes_per_file:
                        writer.commit()
        finally:
            writer.commit()  # also on Ctrl-C / SIGTERM: the finished episodes are kept
    finally:
        env.close()
    return out


def done_pairs(out: Path, committed: list[dict]) -> set[tuple[int, int]]:
    """(task, init state) pairs not to run again: committed episodes and recorded failures."""
    from sct_core.data.dataset import read_failures

    done = {(int(r["task_index"]), int(r["init_state"])) for r in committed}
    return done | {(int(r["task_index"]), int(r["init_state"])) for r in read_failures(out)}


def main(argv: list[str], prog: str) -> int:
    args = tyro.cli(CollectArgs, args=argv, prog=prog)
    for name in ("episodes_per_file", "workers"):
        if getattr(args, name) < 1:
            print(f"{prog}: {name} must be >= 1, got {getattr(args, name)}", file=sys.stderr)
            return 2
    if args.from_hdf5:
        from sct_core.data import libero_hdf5

        try:
            hdf5 = libero_hdf5.Hdf5Args(
                args.from_hdf5, args.out, args.suite, args.image_size, args.vcodec, args.episodes_per_file
            )
        except ValueError as exc:
            print(f"{prog}: {exc}", file=sys.stderr)
            return 2
        return libero_hdf5.main(hdf5, prog)
    from sct_core.evaluation.interruption import Interrupted

    try:
        out = collect(args)
    except ValueError as exc:  # a bad range or dataset folder (DatasetError): one line
        print(f"{prog}: {exc}", file=sys.stderr)
        return 2
    except Interrupted as exc:
        print(f"{prog}: stopped by {exc}; the finished episodes are kept: rerun to resume", file=sys.stderr)
        return 128 + exc.signum
    from sct_core.data.dataset import describe, expert_table

    print(describe(out))
    print(expert_table(out))  # a rerun of a finished collection prints just these
    return 0
