"""An experience memory built from demonstrations: the folders `vla-sct collect` writes
(LeRobotDataset v3.0, `sct_core.data.schema`), for `vla-sct eval --memory-demos DIR ...`.

What a demo adds is what a policy's success adds (`sct_core.episode_memory.MemoryTrail`, the rule
of `sct_core.runner`): the (v, executed env action) pair of every step up to and including the
first goal-holding one (or, with `memory_scope="grasp"`, up to where the gripper had closed and
held) and the termination camera's frame at that first goal step.

Why the demos are replayed instead of read: the stored frames are 64x64 (OpenVLA's bicubic resize
of the 224 render) and went through a video codec, so a v computed from them is not the v the live
controller computes from the env's own render (see docs/tuning.md for the measured difference).
A dataset carries, per episode, its task, initial state and the executed actions, and the embedded
env is deterministic, so the builder resets the run's own env to the demo's initial state, executes
the stored actions and takes v with the run's own feature extractor (the policy's features where
it has them, `ImageFeatures` otherwise) from the run's own render: the features are exactly those
the controller computes at those states. Every replay is checked against the stored proprio
(`observation.state`) and must reach the goal first after its last action; a demo that does not
replay (another physics, a LIBERO HDF5 conversion) is refused with one line naming it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sct_core.data.dataset import _read_data, read_info
from sct_core.data.lerobot_v3 import read_committed
from sct_core.data.schema import DATA_PATH, EPISODES_PATH, INFO_PATH, DatasetError, file_location
from sct_core.episode_memory import MemoryTrail
from sct_core.errors import VlaSctError
from sct_core.memory import ExperienceMemory

# replayed proprio (float32, as stored) may differ from the stored one by float32 rounding only
STATE_TOLERANCE = 1e-5


class DemoMemoryError(VlaSctError, ValueError):
    """A demonstration folder that cannot seed this run's memory (the message says why)."""

    exit_code = 2


@dataclass(frozen=True)
class DemoEpisode:
    task_id: int
    init_state: int
    actions: np.ndarray  # (T, 7) float32, the executed env actions
    states: np.ndarray  # (T, 8) float32, proprio before each action


@dataclass(frozen=True)
class DemoFolder:
    """One collected dataset: its folder, env, suite and `meta/info.json`."""

    path: Path
    env: str
    suite: str
    info: dict

    def episodes(self, task_ids: Iterable[int] | None = None) -> list[DemoEpisode]:
        """The committed episodes (of `task_ids`, default all) in collection order; reads the
        parquet files only (the videos are not needed)."""
        wanted = None if task_ids is None else set(task_ids)
        rows = [
            r for r in read_committed(self.path, self.info) if wanted is None or r["task_index"] in wanted
        ]
        out, data = [], {}
        for row in rows:
            if "init_state" not in row:
                raise DemoMemoryError(
                    f"{self.path}: episode {row['episode_index']} has no init_state (a converted HDF5 "
                    "demo?): it cannot be replayed in the env"
                )
            where = (row["data/chunk_index"], row["data/file_index"])
            if where not in data:
                data[where] = _read_data(
                    self.path / DATA_PATH.format(chunk_index=where[0], file_index=where[1])
                )
            d = data[where]
            rows_of = np.flatnonzero(d["episode_index"] == row["episode_index"])
            if len(rows_of) != row["length"]:
                raise DemoMemoryError(
                    f"{self.path}: episode {row['episode_index']} has {len(rows_of)} data rows, "
                    f"its episodes row says {row['length']}"
                )
            order = rows_of[np.argsort(d["frame_index"][rows_of])]
            out.append(
                DemoEpisode(
                    int(row["task_index"]),
                    int(row["init_state"]),
                    d["action"][order].astype(np.float32),
                    d["observation.state"][order].astype(np.float32),
                )
            )
        return out

    def source_sha256(self) -> str:
        """sha256 over what the memory is built from: meta/info.json, the episodes and data parquet
        files (not the videos: nothing is read from them)."""
        h = hashlib.sha256()
        n_files = len(
            {(r["data/chunk_index"], r["data/file_index"]) for r in read_committed(self.path, self.info)}
        )
        paths = [self.path / INFO_PATH]
        for number in range(n_files):
            paths += [self.path / EPISODES_PATH.format(**file_location(number))]
            paths += [self.path / DATA_PATH.format(**file_location(number))]
        for p in paths:
            h.update(p.relative_to(self.path).as_posix().encode() + b"\0")
            h.update(p.read_bytes())
        return h.hexdigest()


def demo_folders(dirs: Sequence[Path]) -> list[DemoFolder]:
    """The datasets named by `dirs`: each a dataset folder, or a folder whose subfolders are
    (e.g. one per suite). One-line `DemoMemoryError` for a missing or non-dataset folder."""
    out = []
    for d in map(Path, dirs):
        if not d.is_dir():
            raise DemoMemoryError(f"--memory-demos {d}: no such folder")
        subs = (
            [d] if (d / INFO_PATH).is_file() else sorted(p for p in d.iterdir() if (p / INFO_PATH).is_file())
        )
        if not subs:
            raise DemoMemoryError(
                f"--memory-demos {d}: not a demonstration dataset (no meta/info.json in it or its "
                "subfolders); make one with `vla-sct collect`"
            )
        for sub in subs:
            try:
                info = read_info(sub, convert=False)
            except DatasetError as exc:
                raise DemoMemoryError(f"--memory-demos {sub}: {exc}") from None
            vla = info["vla_sct"]
            out.append(DemoFolder(sub.resolve(), vla.get("env", "embedded"), str(vla["suite"]), info))
    seen: dict[Path, int] = {}
    for f in out:
        seen[f.path] = seen.get(f.path, 0) + 1
        if seen[f.path] > 1:
            raise DemoMemoryError(f"--memory-demos names {f.path} twice")
    return out


def check_demo_folders(folders: Sequence[DemoFolder], env: str, suites: Sequence[str]) -> None:
    """Every folder holds demos of this run's env and of one of its suites."""
    for f in folders:
        if f.env != env:
            raise DemoMemoryError(f"--memory-demos {f.path}: demos of env {f.env!r}, this run is on {env!r}")
        if f.suite not in suites:
            raise DemoMemoryError(
                f"--memory-demos {f.path}: demos of suite {f.suite!r}, this run evaluates {', '.join(suites)}"
            )


@dataclass(frozen=True)
class TrailRule:
    """The settings of the memory rule (`SCTConfig` fields the warm-up's controller uses)."""

    termination_camera: str
    grasp_hold_steps: int
    memory_scope: str

    @classmethod
    def of(cls, config) -> TrailRule:
        return cls(config.termination_camera, config.grasp_hold_steps, config.memory_scope)


def replay_demo(
    env, features: Callable, task, demo: DemoEpisode, rule: TrailRule, where: str
) -> ExperienceMemory:
    """What `demo` adds to the memory of `task`, replayed in `env` with `features` (see the module
    docstring); `DemoMemoryError` naming `where` when the replay leaves the recorded path."""
    obs = env.reset(task.task_id, demo.init_state)
    trail = MemoryTrail()
    for t, action in enumerate(demo.actions):
        state = np.r_[obs.eef_pos, obs.eef_quat, obs.gripper].astype(np.float32)
        off = float(np.max(np.abs(state - demo.states[t])))
        if off > STATE_TOLERANCE:
            raise DemoMemoryError(
                f"{where}: the replay leaves the recorded path at step {t} (proprio off by {off:.2g}): "
                "the demos were collected with other physics or another env version"
            )
        feature = np.asarray(features(obs), dtype=np.float32)  # as SCTController.step takes v
        obs = env.step(action)
        goal = bool(env.goal_holds())
        if goal and t < len(demo.actions) - 1:
            raise DemoMemoryError(
                f"{where}: the replay reaches the goal at step {t}, the demo at {len(demo.actions) - 1}"
            )
        trail.add(
            feature,
            action,
            float(action[6]),
            goal,
            lambda o=obs: o.images[rule.termination_camera],
            rule.grasp_hold_steps,
        )
    if trail.first_goal is None:
        raise DemoMemoryError(f"{where}: the replay does not reach the goal after the demo's last action")
    return trail.delta(task.key, True, rule.memory_scope)


def build_demo_memory(
    folders: Sequence[DemoFolder],
    replayer_of: Callable[[str], tuple[object, Callable, list]],
    rule: TrailRule,
    task_ids: Iterable[int] | None = None,
    on_demo: Callable[[str], None] = lambda where: None,
) -> tuple[ExperienceMemory, dict]:
    """The memory of `folders`' demos (of `task_ids`, default all) and its provenance.
    `replayer_of(suite)` gives (env, feature extractor, tasks) of the run for that suite."""
    memory = ExperienceMemory()
    prov_folders, per_task = [], {}
    for folder in folders:
        env, features, tasks = replayer_of(folder.suite)
        by_id = {t.task_id: t for t in tasks}
        demos = folder.episodes(set(by_id) if task_ids is None else set(task_ids) & set(by_id))
        if not demos:
            raise DemoMemoryError(f"--memory-demos {folder.path}: no demo of the evaluated tasks")
        for demo in demos:
            where = f"--memory-demos {folder.path}: task {demo.task_id}, init state {demo.init_state}"
            on_demo(where)
            task = by_id[demo.task_id]
            delta = replay_demo(env, features, task, demo, rule, where)
            memory.merge(delta)
            entry = per_task.setdefault(task.key, {"demos": 0, "pairs": 0, "images": 0, "init_states": []})
            entry["demos"] += 1
            entry["pairs"] += delta.num_steps(task.key)
            entry["images"] += delta.num_images(task.key)
            entry["init_states"].append(demo.init_state)
        prov_folders.append(
            {
                "path": str(folder.path),
                "env": folder.env,
                "suite": folder.suite,
                "policy": folder.info["vla_sct"].get("policy"),
                "demos_used": len(demos),
                "source_sha256": folder.source_sha256(),
            }
        )
    return memory, {"folders": prov_folders, "tasks": per_task}


def memory_sha256(memory: ExperienceMemory) -> str:
    """sha256 of a memory's content (task keys, features, actions, success images, in order)."""
    h = hashlib.sha256()
    for task in memory.tasks():
        h.update(json.dumps(task).encode())
        for a in (memory.features(task), memory.actions(task), memory.success_images(task)):
            h.update(str((a.dtype.str, a.shape)).encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()
