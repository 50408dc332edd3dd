"""One episode of a policy under the SCT controller, step by step, under one of two protocols.

- "first-success" (LIBERO's): the episode ends at the first step where the goal holds (success),
  or at the task's step limit (failure).
- "self-stop" (deployment): the goal check never ends the episode; it ends when the controller
  issues a stop (the action of that step is withheld) or at the step limit, and it succeeds iff
  the goal holds at its last step.

A policy exception, a NaN/ill-shaped action, a simulator or observer error ends the episode with
outcome "error" and the message; `Episode.step()` then returns None. Nothing is raised to the
caller, so one broken episode never kills an evaluation run.

Memory (see `memory_delta`): a successful episode contributes the (feature, executed action) pairs
of its steps up to and including the first step at which the goal held (the steps after that are
not what made it succeed; under self-stop they may be post-success drift) - or, with
`memory_scope="grasp"`, only the approach-and-grasp steps before the gripper had closed and held -
and one success image: the termination camera's frame at that first goal-holding step.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence

import numpy as np

from sct_core.config import SCTConfig, config_to_dict, modules_name
from sct_core.controller import ControllerDecision, SCTController
from sct_core.envs.base import Env, Observation, find_task
from sct_core.episode_memory import ALL_PARTS, MemoryParts, MemoryTrail
from sct_core.episode_results import (
    Finishing,
    check_policy_action,
    describe_error,
    episode_result,
    initial_frame,
    step_record,
    with_error,
)
from sct_core.episode_snapshot import (
    EpisodeSnapshot,
    capture,
    fork_controller,
    memory_sizes,
    restored_controller_state,
)
from sct_core.events import EventKind, StepEvent
from sct_core.memory import ExperienceMemory
from sct_core.policies.base import Policy
from sct_core.records import PROTOCOLS, EpisodeMeta, EpisodeObserver, EpisodeResult, StepRecord
from sct_core.records import episode_id as make_episode_id


class Episode(Finishing):
    """Drive one episode with `start()` then `step()` until `done`; read `result` at the end.
    Between steps, `snapshot()` / `fork(snapshot)` / `restore(snapshot)` branch it
    (`sct_core.episode_snapshot`)."""

    # the episode's own state that a snapshot copies (besides obs and records)
    _SNAPSHOT_FIELDS = tuple("_rng _steps _perturbed _gate_activated _stopped _trail".split())

    def __init__(
        self,
        env: Env,
        policy: Policy,
        controller: SCTController,
        task_id: int,
        init_state: int,
        seed: int,
        protocol: str = "first-success",
        observers: Sequence[EpisodeObserver] = (),
        meta_extra: dict | None = None,
        episode_id: str | None = None,
        max_steps: int | None = None,
        timeout_s: float | None = None,
    ) -> None:
        if protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}; got {protocol!r}")
        if max_steps is not None and max_steps < 1:
            raise ValueError(f"max_steps must be >= 1 or None, got {max_steps}")
        self.env, self.policy, self.controller = env, policy, controller
        self.task = find_task(env, task_id)
        if not 0 <= init_state < self.task.num_init_states:
            raise ValueError(
                f"init_state must be in [0, {self.task.num_init_states}) for task {task_id}, got {init_state}"
            )
        self.init_state, self.seed, self.protocol = init_state, int(seed), protocol
        self.observers = tuple(observers)
        self.meta_extra = dict(meta_extra or {})
        self.timeout_s = timeout_s  # wall-clock limit: the episode ends as "error" past it
        self.env_name = env.name
        self.max_steps = self.task.max_steps if max_steps is None else min(max_steps, self.task.max_steps)
        modules = modules_name(controller.config)
        self.episode_id = episode_id or make_episode_id(
            env.name, env.suite, task_id, init_state, modules, protocol, self.seed
        )
        self.obs: Observation | None = None
        self.records: list[StepRecord] = []
        self._result: EpisodeResult | None = None
        self._started = False
        self.parent_episode_id, self.fork_step = "", None  # set on forks (`fork`)
        self._forks = 0

    # -- public --------------------------------------------------------------------------------
    def start(self, snapshot: EpisodeSnapshot | None = None) -> Observation | None:
        """Reset env, policy and controller (or, from `snapshot`, restore them) and notify
        observers; None if that failed (see result)."""
        if self._started:
            raise RuntimeError("Episode.start() was already called")
        self._started = True
        self._t0 = time.perf_counter()
        if snapshot is not None:
            return self._start_from(snapshot)
        self._rng = np.random.default_rng(self.seed)
        self._steps = 0
        self._perturbed = 0
        self._gate_activated = False
        self._stopped = False
        self._trail = MemoryTrail()
        try:
            self.obs = self.env.reset(self.task.task_id, self.init_state)
            self.policy.reset(self.task, self.seed)
            self.controller.reset(self.task, self.obs, self.env.action_spec)
            self._announce()
        except Exception as exc:  # noqa: BLE001 - any failure ends the episode as "error"
            self._finish("error", describe_error(exc, "reset"))
            return None
        return self.obs

    def _start_from(self, snapshot: EpisodeSnapshot) -> Observation | None:
        try:
            self.restore(snapshot)
            self._announce()
        except Exception as exc:  # noqa: BLE001 - as a failed reset
            self._finish("error", describe_error(exc, "fork"))
            return None
        return self.obs

    def snapshot(self) -> EpisodeSnapshot:
        """This episode between steps (`sct_core.episode_snapshot`). Raises `SnapshotUnsupported`
        saying why when the env or the policy cannot capture its state (a served policy that keeps
        an episode session), RuntimeError before `start()` or after the episode ended."""
        if not self._started:
            raise RuntimeError("Episode.snapshot() before start(): nothing to snapshot yet")
        if self.done:
            raise RuntimeError(
                f"episode {self.episode_id} is finished ({self.result.outcome}): no future to fork"
            )
        env_state, policy_state = capture(self.env, "env"), capture(self.policy, "policy")
        return EpisodeSnapshot(
            episode_id=self.episode_id,
            step=len(self.records),
            env_state=env_state,
            policy_state=policy_state,
            controller_state=self.controller.get_state(),
            episode_state=self._own_state(),
            obs=self.obs,
            records=tuple(self.records),
            memory_sizes=memory_sizes(self.controller.memory, self.task.key),
        )

    def restore(self, snapshot: EpisodeSnapshot) -> None:
        """Rewind this episode (its env, policy and controller) to `snapshot`; later steps continue
        from there and the records after it are dropped (observers are not told)."""
        for k, v in self._own_state(snapshot.episode_state).items():  # first: a failure below
            setattr(self, k, v)  # still ends the episode as "error"
        self.obs, self.records = snapshot.obs, list(snapshot.records)
        self._result, self._started = None, True
        self.env.set_state(snapshot.env_state)
        self.policy.set_state(snapshot.policy_state)
        self.controller.set_state(restored_controller_state(snapshot, self.task.key))

    def fork(
        self,
        snapshot: EpisodeSnapshot,
        *,
        config: SCTConfig | None = None,
        memory: ExperienceMemory | None = None,
        observers=(),
        episode_id: str | None = None,
        meta_extra: dict | None = None,
    ) -> Episode:
        """A new, started episode continuing `snapshot` (taken from this one) on this env and
        policy, with a controller of its own (`fork_controller`: `config`, default the settings at
        the snapshot; `memory`, default the memory as it was then). Its observers get an
        `EpisodeMeta` naming this episode and the fork step; its records start at `snapshot.step`."""
        if snapshot.episode_id != self.episode_id:
            raise ValueError(f"snapshot of {snapshot.episode_id!r} cannot fork episode {self.episode_id!r}")
        controller, start = fork_controller(self.controller, self.policy, snapshot, config, memory)
        self._forks += 1
        child = Episode(
            self.env,
            self.policy,
            controller,
            self.task.task_id,
            self.init_state,
            self.seed,
            self.protocol,
            observers=observers,
            meta_extra={**self.meta_extra, **(meta_extra or {})},
            episode_id=episode_id
            or f"{self.episode_id}-fork{self._forks}-at{snapshot.step}-{modules_name(controller.config)}",
            max_steps=self.max_steps,
        )
        child.parent_episode_id, child.fork_step = self.episode_id, snapshot.step
        child.start(start)
        return child

    def _own_state(self, state: dict | None = None) -> dict:
        """The episode's own snapshot fields (`_SNAPSHOT_FIELDS`; of `state` if given), copied so
        that neither side changes the other's."""
        state = dict(state) if state is not None else {k: getattr(self, k) for k in self._SNAPSHOT_FIELDS}
        state["_rng"], state["_trail"] = copy.deepcopy(state["_rng"]), state["_trail"].copy()
        return state

    def show_recorded(self, physics) -> None:
        """Put the env into a recorded MuJoCo state between steps (`Env.show_physics`, a
        `PhysicsSnapshot` from `sct_core.episode_states`); the policy and the controller keep
        theirs. What a fork from a replayed record continues from."""
        self.obs = self.env.show_physics(self.task.task_id, physics)

    def _announce(self) -> None:
        """Tell the observers the episode (or fork) starts from the current state."""
        meta = EpisodeMeta(
            episode_id=self.episode_id,
            env=self.env_name,
            suite=self.env.suite,
            task=self.task,
            init_state=self.init_state,
            seed=self.seed,
            protocol=self.protocol,
            modules=modules_name(self.controller.config),
            config={**config_to_dict(self.controller.config), **self.meta_extra},
            scene=self.env.scene_info(),
            initial=initial_frame(self.env, self.obs, self._physics()),
            parent_episode_id=self.parent_episode_id,
            fork_step=self.fork_step,
        )
        for obs_ in self.observers:
            obs_.on_episode_start(meta)

    def step(self) -> StepRecord | None:
        """One control step: policy.act, controller.step, env.step, record, notify observers."""
        if not self._started:
            raise RuntimeError("call Episode.start() before step()")
        if self.done:
            raise RuntimeError(f"episode {self.episode_id} is finished ({self._result.outcome})")
        if self.timeout_s is not None and time.perf_counter() - self._t0 > self.timeout_s:
            elapsed = time.perf_counter() - self._t0
            self._finish("error", f"timeout: {elapsed:.1f} s > --episode-timeout-s {self.timeout_s:g}")
            return None
        stage = "policy"
        try:
            t0, d0 = time.perf_counter(), self._drawing()
            action = self.policy.act(self.obs)
            check_policy_action(action, self.env.action_spec)
            t1, d1 = time.perf_counter(), self._drawing()
            stage = "controller"
            decision = self.controller.step(self.obs, action, self._rng)
            t2, d2 = time.perf_counter(), self._drawing()
            stage = "env"
            if not decision.stop:
                self.obs = self.env.step(decision.final_action)
                self._steps += 1
            goal = bool(self.env.goal_holds())
            t3 = time.perf_counter()
            # frames are drawn when first read (by the policy or SCT): their time is the env's
            timings = {"policy": t1 - t0 - (d1 - d0), "sct": t2 - t1 - (d2 - d1), "env": t3 - t2 + d2 - d0}
            record = self._record(decision, goal, timings)
            stage = "observer"
            for obs_ in self.observers:
                obs_.on_step(record)
        except Exception as exc:  # noqa: BLE001 - policy/NaN/simulator/observer errors end the episode
            self._finish("error", describe_error(exc, stage))
            return None
        self.records.append(record)
        self._bookkeep(decision, goal)
        self._maybe_finish(decision, goal)
        return record

    def run(self) -> EpisodeResult:
        """`start()`, then `step()` until done; returns the result (never raises for a failing
        policy, env or observer: see the module docstring)."""
        if self.start() is not None:
            while not self.done:
                self.step()
        return self.result

    def memory_delta(self, parts: MemoryParts = ALL_PARTS) -> ExperienceMemory:
        """What this finished episode adds to the experience memory (empty unless it succeeded;
        only `parts` of it). Its features are computed here (`MemoryTrail.delta`): call it before
        the env is closed or moves to another LIBERO task."""
        scope = self.controller.config.memory_scope
        return self._trail.delta(self.task.key, self.result.outcome == "success", scope, parts)

    # -- internals -----------------------------------------------------------------------------
    def _record(self, decision: ControllerDecision, goal: bool, timings: dict) -> StepRecord:
        step = len(self.records)
        events = list(decision.events)
        if decision.stop:
            events.append(StepEvent(EventKind.ACTION_WITHHELD, step, "action withheld (stop)"))
        if goal and self._trail.first_goal is None:
            events.append(StepEvent(EventKind.GOAL, step, "goal holds"))
        threshold = self.controller.config.quality_threshold
        return step_record(
            self.episode_id,
            step,
            self.obs,
            self.env.data,
            decision,
            goal,
            threshold,
            events,
            timings,
            self._physics(),
        )

    def _drawing(self) -> float:
        """Seconds the env has spent drawing frames so far (0 for an env that does not say)."""
        return float(getattr(self.env, "frame_seconds", 0.0))

    def _physics(self):
        """The env's MuJoCo state now, for replaying the episode exactly (None if it has none)."""
        take = getattr(self.env, "physics_snapshot", None)
        return take() if callable(take) else None

    def _bookkeep(self, decision: ControllerDecision, goal: bool) -> None:
        self._perturbed += int(decision.perturbed)
        self._gate_activated |= decision.gate_open
        if decision.stop:
            return  # nothing was executed: the step adds nothing to the memory
        cfg = self.controller.config
        self._trail.add(
            decision.lazy_feature,  # v is computed in memory_delta, for a success's stored steps
            decision.final_action,
            decision.original_action[6],
            goal,
            lambda: self.obs.images[cfg.termination_camera],
            cfg.grasp_hold_steps,
        )

    def _maybe_finish(self, decision: ControllerDecision, goal: bool) -> None:
        if self.protocol == "first-success" and goal:
            self._finish("success")
        elif decision.stop:
            self._stopped = True
            self._finish("success" if goal else "failure")
        elif len(self.records) >= self.max_steps:
            success = goal and self.protocol == "self-stop"
            self._finish("success" if success else "failure")

    def _finish(self, outcome: str, error: str = "") -> None:
        goal_at_stop = bool(self.records and self.records[-1].goal_holds)
        self._result = episode_result(
            self.episode_id,
            self.env_name,
            self.env.suite,
            self.task.task_id,
            self.init_state,
            self.seed,
            self.protocol,
            self.controller.config,
            outcome=outcome,
            steps=self._steps,
            self_stopped=self._stopped,
            early_stop=self._stopped and not goal_at_stop,
            gate_activated=self._gate_activated,
            perturbed_steps=self._perturbed,
            wall_time_s=time.perf_counter() - self._t0,
            error=error,
            clipped_actions=int(self.env.clipped_actions),
        )
        for obs_ in self.observers:
            try:
                obs_.on_episode_end(self._result)
            except Exception as exc:  # noqa: BLE001 - a failing observer must not hide the outcome
                if not self._result.error:
                    self._result = with_error(self._result, describe_error(exc, "observer"))


def run_episode(*args, **kwargs) -> EpisodeResult:
    """Run one episode to the end (arguments as `Episode`) and return its result."""
    return run_episode_delta(*args, **kwargs)[0]


def run_episode_delta(*args, **kwargs) -> tuple[EpisodeResult, ExperienceMemory]:
    """Run one episode to the end (arguments as `Episode`); returns its result and its memory delta."""
    episode = Episode(*args, **kwargs)
    return episode.run(), episode.memory_delta()
