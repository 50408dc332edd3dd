"""Play a recorded episode back exactly, on any machine: set its recorded states, render them.

`RecordedEpisode` has the stepping surface of `sct_core.runner.Episode` (`start`, `step`, `done`,
`records`, `result`, `snapshot`, `fork`), so the app's timeline and the Rerun recorder consume it
unchanged; but nothing is simulated and no policy or controller runs: each step puts the env into
the state recorded after that step (`Env.show_physics`) and replays the recorded decision (actions,
gate, scores, events). What it shows is the recorded episode, whatever CPU replays it.

A fork from recorded step k re-simulates the episode's first k steps (to rebuild what the record
does not hold: the policy's plan or action queue, the controller's window), then puts the env into
the recorded state before step k, and continues live from there with the fork's settings. On the
CPU that ran the episode the re-simulated state is the recorded one (`fork_matched` says whether
it was); elsewhere the physics is the record's and the policy's and controller's memory of the
first k steps comes from the re-simulation.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from sct_core.config import SCTConfig
from sct_core.envs.base import Env, Observation, SnapshotUnsupported, find_task
from sct_core.episode_memory import ALL_PARTS, MemoryParts
from sct_core.episode_results import Finishing, initial_frame
from sct_core.episode_states import RecordedStates
from sct_core.memory import ExperienceMemory
from sct_core.records import EpisodeMeta, EpisodeResult, LWMEDiagnostics, StepRecord, TerminationDiagnostics
from sct_core.runner import Episode


@dataclass(frozen=True)
class RecordedStep:
    """A place on a recorded episode's timeline: before its step `step` (0-based)."""

    episode_id: str
    step: int


class RecordedEpisode(Finishing):
    """A recorded episode replayed on `env` from `states` (see the module docstring).
    `resimulate()` (optional) returns the episode unstarted and unobserved on the same env, its
    policy and its round's memory, for forks."""

    _noun = "replay"
    replayed = True  # for views: this run shows a record, the knobs do not change it

    def __init__(
        self,
        env: Env,
        states: RecordedStates,
        observers: Sequence = (),
        meta_extra: dict | None = None,
        resimulate: Callable[[], Episode] | None = None,
    ) -> None:
        self.env, self.states = env, states
        m = states.meta
        self.task = find_task(env, int(m["task_id"]))
        if m["env"] != env.name or m["suite"] != env.suite:
            raise ValueError(f"the record is of {m['env']}/{m['suite']}, the env {env.name}/{env.suite}")
        self.episode_id, self.init_state, self.seed = m["episode_id"], int(m["init_state"]), int(m["seed"])
        self.protocol = m["protocol"]
        self.observers = tuple(observers)
        self.meta_extra = dict(meta_extra or {})
        self.records: list[StepRecord] = []
        self.obs: Observation | None = None
        self.controller = None  # nothing decides anything: the decisions are the record's
        self.fork_matched: bool | None = None  # after a fork: did the re-simulation reach the record?
        self._resimulate = resimulate
        self._result: EpisodeResult | None = None
        self._started = False

    def start(self) -> Observation:
        if self._started:
            raise RuntimeError("RecordedEpisode.start() was already called")
        self._started = True
        physics = self.states.physics(0)
        self.obs = self.env.show_physics(self.task.task_id, physics)
        m = self.states.meta
        meta = EpisodeMeta(
            episode_id=self.episode_id,
            env=m["env"],
            suite=m["suite"],
            task=self.task,
            init_state=self.init_state,
            seed=self.seed,
            protocol=self.protocol,
            modules=m["modules"],
            config={**m["config"], **self.meta_extra},
            scene=self.env.scene_info(),
            initial=initial_frame(self.env, self.obs, physics),
            parent_episode_id=m.get("parent_episode_id") or "",
            fork_step=m.get("fork_step"),
        )
        for observer in self.observers:
            observer.on_episode_start(meta)
        if self.states.steps == 0:
            self._finish()
        return self.obs

    def step(self) -> StepRecord:
        """Show the next recorded step."""
        if not self._started:
            raise RuntimeError("call start() before step()")
        if self.done:
            raise RuntimeError(f"the replay of {self.episode_id} is finished")
        t = len(self.records)
        physics = self.states.physics(t + 1)
        self.obs = self.env.show_physics(self.task.task_id, physics)
        record = self._record(t, physics)
        for observer in self.observers:
            observer.on_step(record)
        self.records.append(record)
        if len(self.records) == self.states.steps:
            self._finish()
        return record

    def run(self) -> EpisodeResult:
        self.start()
        while not self.done:
            self.step()
        return self.result

    def memory_delta(self, parts: MemoryParts = ALL_PARTS) -> ExperienceMemory:
        """A replay adds nothing to the memory (the run that was recorded already did)."""
        return ExperienceMemory()

    def snapshot(self) -> RecordedStep:
        if self._resimulate is None:
            raise SnapshotUnsupported("this replayed record has no way to re-simulate: it cannot be forked")
        return RecordedStep(self.episode_id, len(self.records))

    def fork(
        self, at: RecordedStep, *, config: SCTConfig | None = None, observers: Sequence = (), **changes
    ) -> Episode:
        """A live episode from the recorded state before step `at.step` (module docstring)."""
        if self._resimulate is None:
            raise SnapshotUnsupported("this replayed record has no way to re-simulate: it cannot be forked")
        live = self._resimulate()
        if live.start() is None:
            raise RuntimeError(f"re-simulating the first {at.step} steps failed: {live.result.error}")
        for _ in range(at.step):
            if live.done or live.step() is None:
                raise RuntimeError(f"the re-simulation ended before step {at.step + 1}: {live.result.error}")
        recorded = self.states.physics(at.step)
        self.fork_matched = bool(np.array_equal(live.env.physics_snapshot().state, recorded.state))
        live.show_recorded(recorded)
        snapshot = replace(live.snapshot(), records=tuple(self.records[: at.step]))
        return live.fork(snapshot, config=config, observers=observers, **changes)

    def _record(self, t: int, physics) -> StepRecord:
        a, meta = self.states.arrays, self.states.meta
        lwme = None
        if meta["lwme"][t] is not None:
            supported, reason = meta["lwme"][t]
            mean = a["lwme_mean"][t]
            lwme = LWMEDiagnostics(
                supported,
                reason,
                None if math.isnan(mean[0]) else mean.copy(),
                None,
                float(a["n_eff"][t]),
                float(a["lwme_max_weight"][t]),
            )
        termination = None
        if not math.isnan(a["tau"][t]):
            termination = TerminationDiagnostics(
                float(a["s_max"][t]), int(a["best_index"][t]), float(a["tau"][t])
            )
        return StepRecord(
            episode_id=self.episode_id,
            step=t,
            sim_time=float(a["sim_time"][t]),
            original_action=a["original_action"][t].copy(),
            final_action=a["final_action"][t].copy(),
            perturbed=bool(a["perturbed"][t]),
            scores=self.states.scores(t),
            quality_threshold=float(a["quality_threshold"][t]),
            gate_open=bool(a["gate_open"][t]),
            lwme=lwme,
            termination=termination,
            stop=bool(a["stop"][t]),
            goal_holds=bool(a["goal_holds"][t]),
            eef_pos=a["eef_pos"][t].copy(),
            eef_quat=a["eef_quat"][t].copy(),
            bare_eef_pos=a["bare_eef_pos"][t].copy(),
            gripper=float(a["gripper"][t]),
            images=self.obs.images,
            body_xpos=self.env.data.xpos.copy(),
            body_xquat=self.env.data.xquat.copy(),
            events=self.states.events(t),
            physics=physics,
        )

    def _finish(self) -> None:
        self._result = self.states.result()
        for observer in self.observers:
            observer.on_episode_end(self._result)
