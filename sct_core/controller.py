"""The SCT control layer around any policy: evaluate, gate, perturb, terminate (paper Sec. 2).

`SCTController.step(obs, policy_action, rng)` is called once per control step with the
observation the policy acted on and the action it asked for, and returns a `ControllerDecision`:
the action to execute and everything the step record needs to explain it.

- Trajectory Evaluation (module A) scores the executed end-effector path, i.e. the poses observed
  so far (reset pose included); once `window` poses exist the last `window` of them are scored,
  once ("once") or every step ("sliding"). Every row scores, so runs without A+B can tune the
  threshold.
- The gate (`SCTConfig.gate`, default module A's: quality < `quality_threshold`) decides from the
  scores when the perturbation window is open; while it is, the perturber (`SCTConfig.perturber`,
  default module B's LWME, Eq. 4-7) gives the executed action.
- The terminator (`SCTConfig.terminator`, default module C's Pearson match to the task's success
  images > tau) decides the stop. A stop refers to the observation passed in: the runner then
  withholds the action.

The feature v of `obs` (`sct_core.features.feature_of`) is computed when first read: by a module
at its step, or by the memory when a successful episode's steps are stored; other steps never
draw its camera frame.

The modules are chosen by name from `sct_core.sct_modules.registry` and called through the
Protocols of `sct_core.sct_modules.base`; the controller keeps what every choice shares (the
scores, the module switches, the gripper rule, the displacement, the control conditions).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from sct_core.config import SCTConfig, config_to_dict
from sct_core.control_conditions import draw_stop_step, shuffled_actions
from sct_core.envs.base import ActionSpec, Observation, TaskSpec, validate_action
from sct_core.events import EventKind, StepEvent
from sct_core.features import LazyFeature, feature_of
from sct_core.memory import ExperienceMemory
from sct_core.policies.base import FeatureExtractor
from sct_core.records import LWMEDiagnostics, TerminationDiagnostics
from sct_core.sct_modules.base import Gate, Perturber, StepContext, Terminator
from sct_core.sct_modules.registry import KINDS, build_module
from sct_core.trajectory import TrajectoryEvaluator, TrajectoryScores


@dataclass(frozen=True)
class ControllerDecision:
    final_action: np.ndarray  # (7,) what to send to the env (unless `stop`)
    original_action: np.ndarray  # (7,) the policy's action, validated
    perturbed: bool
    scores: TrajectoryScores | None  # latest evaluation; None before the window is full
    gate_open: bool  # gate state when this step's action was chosen
    lwme: LWMEDiagnostics | None  # None when no perturbation was attempted
    termination: TerminationDiagnostics | None  # None when module C is off
    stop: bool
    displacement: np.ndarray  # (3,) metres: accumulated sum of pos_scale * (final - original)[:3]
    # v of `obs` on demand (the memory stores it for successful episodes; `sct_core.features`)
    lazy_feature: LazyFeature
    events: tuple[StepEvent, ...] = ()

    @property
    def feature(self) -> np.ndarray:
        """The visual feature v of `obs` (computed now if no module read it at its step)."""
        return self.lazy_feature.value


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(old: SCTConfig, new: SCTConfig) -> dict[str, list]:
    """{path: [old, new]} for every field that differs (plain JSON values)."""
    a, b = _flatten(config_to_dict(old)), _flatten(config_to_dict(new))
    return {k: [a[k], b[k]] for k in a if a[k] != b[k]}


# Per-episode fields of `SCTController` that `get_state` copies as they are (immutable values);
# the modules' own go in its "modules" entry.
_EPISODE_STATE = ("_task", "_key", "_t", "_scores", "_evaluated", "_stop_at")


class SCTController:
    """Wraps a policy's actions with the three SCT modules. One instance serves many episodes."""

    def __init__(
        self,
        config: SCTConfig,
        memory: ExperienceMemory,
        features: FeatureExtractor,
        action_spec: ActionSpec | None = None,
    ) -> None:
        if not isinstance(config, SCTConfig):
            raise ValueError(f"config must be an SCTConfig, got {type(config).__name__}")
        self.memory = memory
        self.features = features
        self._spec = action_spec
        self._pending: SCTConfig | None = None
        self._modules: dict[str, tuple[str, object]] = {}  # kind -> (name, the module)
        self._apply(config)
        self._task: TaskSpec | None = None

    def sibling(
        self, config: SCTConfig, memory: ExperienceMemory, features: FeatureExtractor
    ) -> SCTController:
        """A new controller for the same action spec (a fork's own, `sct_core.episode_snapshot`)."""
        return SCTController(config, memory, features, self._spec)

    # -- configuration -------------------------------------------------------------------------
    @property
    def config(self) -> SCTConfig:
        return self._cfg

    def update_config(self, new_cfg: SCTConfig) -> None:
        """Use `new_cfg` from the next `step` on (the change is listed in that step's events)."""
        if not isinstance(new_cfg, SCTConfig):
            raise ValueError(f"new_cfg must be an SCTConfig, got {type(new_cfg).__name__}")
        self._pending = new_cfg

    @property
    def gate(self) -> Gate:
        return self._modules["gate"][1]

    @property
    def perturber(self) -> Perturber:
        return self._modules["perturber"][1]

    @property
    def terminator(self) -> Terminator:
        return self._modules["terminator"][1]

    def _apply(self, cfg: SCTConfig) -> None:
        """Use `cfg`; a module whose name it changes is built afresh (a kept one keeps its state
        and reads the new settings from its next call)."""
        self._cfg = cfg
        self._evaluator = TrajectoryEvaluator(cfg.trajectory)
        for kind in KINDS:
            name = getattr(cfg, kind)
            if self._modules.get(kind, (None,))[0] != name:
                self._modules[kind] = (name, build_module(kind, name))

    def set_memory(self, memory: ExperienceMemory) -> None:
        """Swap the experience memory (e.g. after the app reloads it, or an evaluation round's
        snapshot); used from the next step. The termination detector is kept if the task's
        success images are equal."""
        self.memory = memory
        self._shuffled = None

    # -- episode -------------------------------------------------------------------------------
    def reset(self, task: TaskSpec, obs: Observation, action_spec: ActionSpec | None = None) -> None:
        """Start an episode on `task` whose first observation is `obs`."""
        if action_spec is not None:
            self._spec = action_spec
        if self._spec is None:
            raise ValueError("SCTController needs the env's action_spec (pass it to __init__ or reset)")
        if self._pending is not None:
            self._apply(self._pending)
            self._pending = None
        for _, module in self._modules.values():
            module.reset()
        self._task = task
        self._key = task.key
        self._positions = [np.asarray(obs.eef_pos, dtype=np.float64).copy()]
        self._quats = [np.asarray(obs.eef_quat, dtype=np.float64).copy()]
        self._t = 0
        self._scores: TrajectoryScores | None = None
        self._evaluated = False
        self._displacement = np.zeros(3)
        self._stop_at: int | None = None  # the random-stop control's step (drawn at step 0)
        self._shuffled: ExperienceMemory | None = None  # the shuffled-actions control's memory

    def get_state(self) -> dict:
        """This episode's controller state (trajectory window, the modules' state, counters,
        displacement, settings and memory), for `set_state` on this or another controller."""
        if self._task is None:
            raise RuntimeError("call SCTController.reset(task, obs) before get_state()")
        state = {k: getattr(self, k) for k in _EPISODE_STATE}
        state.update(
            positions=list(self._positions),  # the poses themselves are never changed in place
            quats=list(self._quats),
            displacement=self._displacement.copy(),
            modules={kind: (name, module.get_state()) for kind, (name, module) in self._modules.items()},
            config=self._cfg,
            pending=self._pending,
            spec=self._spec,
            memory=self.memory,
        )
        return state

    def set_state(self, state: dict) -> None:
        """Continue an episode from `get_state()`'s result (its settings included; a later
        `update_config` still applies from the next step)."""
        self._spec = state["spec"]
        if state["config"] is not self._cfg:
            self._apply(state["config"])
        self._pending = state["pending"]
        self.memory = state["memory"]
        self._shuffled = None
        for k in _EPISODE_STATE:
            setattr(self, k, state[k])
        self._positions, self._quats = list(state["positions"]), list(state["quats"])
        self._displacement = state["displacement"].copy()
        for kind, (name, module) in self._modules.items():
            saved, module_state = state["modules"][kind]
            if saved == name:
                module.set_state(module_state)
            else:  # settings that choose another module (a fork's): it starts from its reset
                module.reset()

    def _record_pose(self, obs: Observation) -> None:
        # Step 0's obs is the reset observation, already on the path.
        if self._t > 0:
            self._positions.append(np.asarray(obs.eef_pos, dtype=np.float64).copy())
            self._quats.append(np.asarray(obs.eef_quat, dtype=np.float64).copy())

    def step(
        self, obs: Observation, policy_action: np.ndarray, rng: np.random.Generator
    ) -> ControllerDecision:
        if self._task is None:
            raise RuntimeError("call SCTController.reset(task, obs) before step()")
        events: list[StepEvent] = []
        if self._pending is not None:
            self._apply_pending(events)
        cfg = self._cfg
        action = validate_action(policy_action)
        self._record_pose(obs)
        feature = feature_of(self.features, obs)  # v when a module (or the memory) reads it
        scored = self._evaluate()
        ctx = StepContext(
            t=self._t,
            config=cfg,
            task=self._key,
            obs=obs,
            action=action,
            closing=bool(action[6] > 0),
            lazy_feature=feature,
            memory=self.memory,
            spec=self._spec,
            scores=self._scores,
            new_scores=scored,
            events=events,
        )
        gate = self.gate
        if cfg.module_ab:
            gate.update(ctx)
        elif gate.is_open:
            gate.close()
            ctx.event(EventKind.GATE_CLOSED, "gate closed (module A+B off)", reason="module A+B off")
        gate_now = gate.is_open

        final, lwme, perturbed = action, None, False
        if gate_now:
            final, lwme, perturbed = self._perturb(ctx, rng)
            gate.after_action(ctx)

        termination, stop = self.terminator.decide(ctx) if cfg.module_c else (None, False)
        if self._random_stop(rng) and not stop:
            stop = True
            ctx.event(EventKind.STOP_ISSUED, "stop issued (random-stop control)", cause="random")
        self._t += 1
        return ControllerDecision(
            final_action=final,
            original_action=action,
            perturbed=perturbed,
            scores=self._scores,
            gate_open=gate_now,
            lwme=lwme,
            termination=termination,
            stop=stop,
            displacement=self._displacement.copy(),
            lazy_feature=feature,
            events=tuple(events),
        )

    def _apply_pending(self, events: list[StepEvent]) -> None:
        """The config `update_config` left, listed in this step's events (and the gate's closing
        when another gate replaces an open one)."""
        changed = config_changes(self._cfg, self._pending)
        old_gate = self.gate
        self._apply(self._pending)
        self._pending = None
        if changed:
            text = "config changed: " + "; ".join(f"{k}: {a!r} -> {b!r}" for k, (a, b) in changed.items())
            events.append(self._event(EventKind.CONFIG_CHANGED, text, changed=changed))
        if self.gate is not old_gate and old_gate.is_open:
            text = "gate closed (another gate module)"
            events.append(self._event(EventKind.GATE_CLOSED, text, reason="gate module changed"))

    def _event(self, kind: EventKind, text: str, **data: object) -> StepEvent:
        """An event of the step being decided (`self._t`, the record's step)."""
        return StepEvent(kind, self._t, text, data)

    # -- shared by every module choice ---------------------------------------------------------
    def _evaluate(self) -> bool:
        """Score the path (every row, so runs without A+B can tune the threshold); True when
        this step made a new evaluation."""
        cfg = self._cfg
        if len(self._positions) < cfg.window:
            return False
        if self._evaluated and cfg.reevaluate == "once":
            return False
        pos = np.asarray(self._positions[-cfg.window :])
        quat = np.asarray(self._quats[-cfg.window :])
        self._scores = self._evaluator.evaluate(pos, quat, self._spec.control_dt)
        self._evaluated = True
        return True

    def _perturb(
        self, ctx: StepContext, rng: np.random.Generator
    ) -> tuple[np.ndarray, LWMEDiagnostics | None, bool]:
        """The perturber's action (reading the memory of `_lwme_memory`), with the policy's gripper
        command kept unless `perturb_gripper`, and the displacement it adds."""
        action = ctx.action
        proposal = self.perturber.perturb(dataclasses.replace(ctx, memory=self._lwme_memory()), rng)
        if proposal.action is None:
            return action, proposal.lwme, False
        final = validate_action(proposal.action, "the perturber's action").copy()
        if not self._cfg.perturb_gripper:
            final[6] = action[6]
        executed_original = np.clip(action, self._spec.low, self._spec.high)
        self._displacement += self._spec.pos_scale * (final - executed_original)[:3]
        ctx.event(EventKind.PERTURBED, "perturbation applied")
        return final, proposal.lwme, True

    def _lwme_memory(self) -> ExperienceMemory:
        """The memory the perturber reads (LWME's): the real one, or under the shuffled-actions
        control the task's entries with their actions permuted (built once per episode and memory)."""
        if self._cfg.memory_actions == "real":
            return self.memory
        if self._shuffled is None:
            self._shuffled = shuffled_actions(self.memory, self._key)
        return self._shuffled

    def _random_stop(self, rng: np.random.Generator) -> bool:
        """The random-stop control (`random_stop_rate` > 0): its stop step is drawn at step 0 from
        a child of the episode's generator (`spawn` leaves the episode's own stream as it is)."""
        if self._cfg.random_stop_rate <= 0:
            return False
        if self._t == 0:
            cfg = self._cfg
            self._stop_at = draw_stop_step(rng.spawn(1)[0], cfg.random_stop_rate, cfg.random_stop_steps)
        return self._stop_at is not None and self._t == self._stop_at
