"""Fork an episode at any step: `EpisodeSnapshot`s and continuing from them.

`Episode.snapshot()` (taken between steps) captures everything that shapes the rest of an episode:

- the env's state (`Env.get_state`: MuJoCo's integration state, the env's counters, on LIBERO
  robosuite's controller and gripper ramp; see `sct_core.envs.snapshot`),
- the policy's state (`Policy.get_state`: the scripted plan and RNG, a queued action chunk),
- the controller's state (`SCTController.get_state`: trajectory window, gate, held counters,
  displacement, settings, the memory it reads),
- the episode's own bookkeeping, its RNG (which also drives the perturbation noise), the next
  observation and the records so far.

`Episode.fork(snapshot, config=...)` makes a new episode that continues from the snapshot (with the
same settings it reproduces the original step for step); `Episode.restore(snapshot)` rewinds the
episode itself. The env and the policy are shared objects: a fork takes them over, so the episode it
came from must not be stepped again unless it is restored first.

A fork tells its observers where it came from: its `EpisodeMeta` has `parent_episode_id` and
`fork_step` (the recorder writes them into the recording's properties).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import pickle
import types
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sct_core.config import SCTConfig, modules_name
from sct_core.envs.base import Observation, SnapshotUnsupported
from sct_core.features import features_for
from sct_core.memory import ExperienceMemory
from sct_core.records import StepRecord

if TYPE_CHECKING:
    from sct_core.runner import Episode

__all__ = ["EpisodeSnapshot", "SnapshotUnsupported", "fork_episode", "restore_episode", "take_snapshot"]


@dataclass(frozen=True)
class EpisodeSnapshot:
    """An episode between two steps (see the module docstring). `step` is the index of the next
    step: a fork's first new record has `step == snapshot.step`."""

    episode_id: str  # the episode it was taken from
    step: int
    env_state: object
    policy_state: object
    controller_state: dict
    episode_state: dict  # the episode's counters and RNG (`Episode._SNAPSHOT_FIELDS`)
    obs: Observation  # what the policy acts on next (its images are the last record's)
    records: tuple[StepRecord, ...]  # the steps before `step` (shared with the episode)
    memory_sizes: tuple[int, int] | None = None  # the task's (steps, images) in the memory; None: any

    def state_bytes(self) -> int:
        """Pickled size of what the snapshot owns: without the observation's images (the last
        record holds them), the records, the memory and the per-step features and poses (shared
        with the episode, referenced rather than copied)."""
        ctrl = {k: v for k, v in self.controller_state.items() if k not in ("memory", "positions", "quats")}
        own = {k: v for k, v in self.episode_state.items() if k not in ("_feats", "_acts", "_success_image")}
        obs = dataclasses.replace(self.obs, images={})
        buf = io.BytesIO()
        _Sizer(buf, protocol=5).dump((self.env_state, self.policy_state, ctrl, own, obs))
        return buf.tell()


class _Sizer(pickle.Pickler):
    """Pickles for size only: functions (the scripted plan's targets, shared code) count as a name."""

    def reducer_override(self, obj):
        if isinstance(obj, types.FunctionType):
            return str, (obj.__qualname__,)
        return NotImplemented


def take_snapshot(episode: Episode) -> EpisodeSnapshot:
    """The episode's state now (between steps). Raises `SnapshotUnsupported` with the reason when
    the env or the policy cannot capture theirs (a remote policy), RuntimeError before `start()`
    or after the episode ended."""
    if not episode._started:
        raise RuntimeError("Episode.snapshot() before start(): nothing to snapshot yet")
    if episode.done:
        raise RuntimeError(
            f"episode {episode.episode_id} is finished ({episode.result.outcome}): no future to fork"
        )
    env_state = _get_state(episode.env, "env")
    policy_state = _get_state(episode.policy, "policy")
    state = {k: getattr(episode, k) for k in episode._SNAPSHOT_FIELDS}
    state["_rng"] = copy.deepcopy(state["_rng"])
    state["_feats"], state["_acts"] = list(state["_feats"]), list(state["_acts"])
    return EpisodeSnapshot(
        episode_id=episode.episode_id,
        step=len(episode.records),
        env_state=env_state,
        policy_state=policy_state,
        controller_state=episode.controller.get_state(),
        episode_state=state,
        obs=episode.obs,
        records=tuple(episode.records),
        memory_sizes=_sizes(episode.controller.memory, episode.task.key),
    )


def _sizes(memory: ExperienceMemory, key: str) -> tuple[int, int]:
    return memory.num_steps(key), memory.num_images(key)


def memory_prefix(memory: ExperienceMemory, key: str, steps: int, images: int) -> ExperienceMemory:
    """`memory` as it was when task `key` held `steps` steps and `images` images: the memory itself
    if unchanged, else its first entries (a memory only appends); ValueError when that cannot be
    rebuilt (it holds fewer, or it was full and may have evicted what was there)."""
    have = _sizes(memory, key)
    if have == (steps, images):
        return memory
    full = (memory.capacity_steps_per_task, memory.capacity_images_per_task)
    if steps > have[0] or images > have[1]:
        raise ValueError(
            f"the memory holds less of {key} {have} than then {(steps, images)}: it was replaced"
        )
    if (have[0] >= full[0] and steps < have[0]) or (have[1] >= full[1] and images < have[1]):
        raise ValueError(f"the memory of {key} reached its capacity {full}: what was there may be evicted")
    out = ExperienceMemory(*full)
    out.extend(key, memory.features(key)[:steps], memory.actions(key)[:steps])
    out.add_images(key, memory.success_images(key)[:images])
    return out


def _feature_settings(cfg: SCTConfig) -> tuple:
    return cfg.feature_camera, cfg.feature_size, cfg.feature_grayscale


def _get_state(part: object, what: str) -> object:
    get = getattr(part, "get_state", None)
    if not callable(get):
        name = getattr(part, "name", type(part).__name__)
        raise SnapshotUnsupported(f"{what} {name!r} has no get_state(): its episodes cannot be forked")
    return get()


def restore_episode(episode: Episode, snapshot: EpisodeSnapshot) -> None:
    """Put `episode` (its env, policy and controller) back to `snapshot`; later steps continue
    from there and the records after it are dropped."""
    state = dict(snapshot.episode_state)
    state["_rng"] = copy.deepcopy(state["_rng"])
    state["_feats"], state["_acts"] = list(state["_feats"]), list(state["_acts"])
    for k, v in state.items():  # first: a failure below can still end the episode as "error"
        setattr(episode, k, v)
    episode.obs = snapshot.obs
    episode.records = list(snapshot.records)
    episode._result = None
    episode._started = True
    episode.env.set_state(snapshot.env_state)
    episode.policy.set_state(snapshot.policy_state)
    controller = dict(snapshot.controller_state)
    if snapshot.memory_sizes is not None:  # the memory may have grown since (the app adds successes)
        controller["memory"] = memory_prefix(controller["memory"], episode.task.key, *snapshot.memory_sizes)
    episode.controller.set_state(controller)


def fork_episode(
    parent: Episode,
    snapshot: EpisodeSnapshot,
    *,
    config: SCTConfig | None = None,
    memory: ExperienceMemory | None = None,
    observers=(),
    episode_id: str | None = None,
    meta_extra: dict | None = None,
) -> Episode:
    """A new, started episode continuing `snapshot` (taken from `parent`) on parent's env and
    policy, with a controller of its own: `config` (default: the settings at the snapshot) and
    `memory` (default: the memory the controller read at the snapshot, as it was then even if it
    has grown since: `memory_prefix`). Its observers get an
    `EpisodeMeta` naming the parent and the fork step; its records start at `snapshot.step`."""
    from sct_core.runner import Episode

    if snapshot.episode_id != parent.episode_id:
        raise ValueError(f"snapshot of {snapshot.episode_id!r} cannot fork episode {parent.episode_id!r}")
    state = dict(snapshot.controller_state)
    if config is not None:
        if not isinstance(config, SCTConfig):
            raise ValueError(f"config must be an SCTConfig, got {type(config).__name__}")
        state.update(config=config, pending=None)
    pinned = snapshot.memory_sizes
    if memory is not None:
        state["memory"], pinned = memory, None
    cfg = state["pending"] or state["config"]
    features = parent.controller.features
    if _feature_settings(state["config"]) != _feature_settings(snapshot.controller_state["config"]):
        features = features_for(parent.policy, state["config"])  # e.g. another feature camera
    from sct_core.stack import new_controller  # stack imports the runner, which imports this

    controller = new_controller(state["config"], state["memory"], features, state["spec"])
    parent._forks += 1
    child = Episode(
        parent.env,
        parent.policy,
        controller,
        parent.task.task_id,
        parent.init_state,
        parent.seed,
        parent.protocol,
        observers=observers,
        meta_extra={**parent.meta_extra, **(meta_extra or {})},
        episode_id=episode_id
        or f"{parent.episode_id}-fork{parent._forks}-at{snapshot.step}-{modules_name(cfg)}",
        max_steps=parent.max_steps,
    )
    child.parent_episode_id, child.fork_step = parent.episode_id, snapshot.step
    child.start(dataclasses.replace(snapshot, controller_state=state, memory_sizes=pinned))
    return child
