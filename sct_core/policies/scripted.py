"""A scripted stand-in for a VLA policy: plans from privileged state, fails through explicit knobs.

This is *not* a learned policy. It reads `task.subgoals` and `obs.privileged`, runs a fixed motion
plan per subgoal (approach, descend, grasp, lift, carry, lower, release; push; pull/push a drawer
handle; see `scripted_plans`) and servoes the gripper to each waypoint with 7-D OSC-style delta
actions. Its failure modes are seeded knobs of `ScriptedPolicyConfig`.

Privileged observation contract (the embedded env and the LIBERO adapter provide the same keys):
- `table_z` (1,): height of the table top.
- for every object named in the task's subgoals: `{name}_pos` (3,) centre of the object (centre of
  its bounding box), `{name}_quat` (4,) wxyz, `{name}_half_size` (3,) world axis-aligned half
  extents (grasp and place heights come from these);
- for articulated objects (drawers): `{name}_handle_pos` (3,) and `{name}_joint` (1,) the slide
  in metres (0 = closed); the pull direction is the horizontal direction from `{name}_pos` to the
  handle.

Modelling choice (stated honestly, it is what makes the paper's premise testable here): one
per-episode latent "confusion" c ~ Beta(a, b) scales every knob. An episode with a large c gets a
large grasp offset (the paper's "subtle spatial deviation") *and* moves jerkily early on (extra
noise in the first `early_steps`, oscillation near targets), while an episode with c near 0 moves
cleanly and grasps centrally. So early trajectory quality predicts failure by construction; a real
VLA may or may not behave like this.

Two presets are test subjects for the SCT mechanisms, not models of a VLA: `decoupled` draws the
grasp offset's scale from a second, independent confusion (so module A's predictive value is
measured, not built in), and `open-loop` approaches and descends to its grasp point by dead
reckoning on its own commands (so a displacement of the hand, e.g. a corrective pull of module B,
is kept instead of servoed away before the grasp).
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from sct_core.envs.base import ActionSpec, Observation, TaskSpec
from sct_core.policies.scripted_plans import CLOSE, OPEN, Move, held, plan
from sct_core.rotations import quat_conjugate, quat_log, quat_multiply, quat_normalize

POST_SUCCESS = ("hold", "regrasp", "drift")
_OPEN_LOOP_MOVES = ("approach", "descend")  # the moves `open_loop_grasp` runs without feedback
_FIXED = ("spec", "config")  # set at construction; not part of an episode's state


@dataclass(frozen=True)
class ScriptedPolicyConfig:
    grasp_offset: float = 0.0  # metres: xy grasp offset magnitude at confusion 1
    action_noise: float = 0.0  # per-step Gaussian std (action units) at confusion 1
    early_jerk: float = 0.0  # extra per-step std in the first `early_steps` at confusion 1
    early_steps: int = 40
    hesitation: float = 0.0  # amplitude (action units) of oscillation near targets at confusion 1
    hesitation_radius: float = 0.06  # metres from a waypoint where hesitation kicks in
    post_success: str = "hold"  # what it does after its plan is done: "hold" | "regrasp" | "drift"
    drift_speed: float = 0.3  # action units of the post-success random walk
    confusion_a: float = 1.0  # Beta(a, b) of the per-episode confusion c
    confusion_b: float = 1.0
    gain: float = 1.2  # proportional gain from position error to action
    max_retries: int = 2  # re-attempts of a subgoal after a missed grasp or a drop
    drawer_travel: float = 0.13  # how far it pulls a drawer out (m)
    offset_independent: bool = False  # grasp offset scaled by its own confusion, not the jerk's
    open_loop_grasp: bool = False  # approach/descend by dead reckoning: hand displacements are kept

    def __post_init__(self) -> None:
        nonneg = ("grasp_offset", "action_noise", "early_jerk", "hesitation", "drift_speed")
        for name in nonneg:
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"ScriptedPolicyConfig.{name} must be a finite number >= 0, got {v!r}")
        for name in ("hesitation_radius", "confusion_a", "confusion_b", "gain", "drawer_travel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"ScriptedPolicyConfig.{name} must be a finite number > 0, got {v!r}")
        for name in ("early_steps", "max_retries"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"ScriptedPolicyConfig.{name} must be an int >= 0, got {v!r}")
        for name in ("offset_independent", "open_loop_grasp"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ScriptedPolicyConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.post_success not in POST_SUCCESS:
            raise ValueError(
                f"ScriptedPolicyConfig.post_success must be one of {POST_SUCCESS}, got {self.post_success!r}"
            )

    @classmethod
    def expert(cls) -> ScriptedPolicyConfig:
        """Every failure knob at zero: the clean expert."""
        return cls()

    @classmethod
    def default(cls) -> ScriptedPolicyConfig:
        """The VLA-like setting: misses some grasps, moves jerkily when confused, keeps acting."""
        return cls(
            grasp_offset=0.045,
            action_noise=0.15,
            early_jerk=0.5,
            hesitation=0.35,
            post_success="regrasp",
            confusion_a=1.0,
            confusion_b=1.6,
        )

    @classmethod
    def decoupled(cls) -> ScriptedPolicyConfig:
        """`default`, with a grasp offset independent of the early jerk (a test subject, not a VLA)."""
        return dataclasses.replace(cls.default(), offset_independent=True)

    @classmethod
    def open_loop(cls) -> ScriptedPolicyConfig:
        """`default`, committing open-loop to its grasp point (a test subject, not a VLA)."""
        return dataclasses.replace(cls.default(), open_loop_grasp=True)


class ScriptedPolicy:
    """Implements `sct_core.policies.base.Policy` (see the module docstring)."""

    name = "scripted"

    def __init__(self, action_spec: ActionSpec, config: ScriptedPolicyConfig | None = None):
        if not isinstance(action_spec, ActionSpec):
            raise ValueError(f"action_spec must be an ActionSpec, got {type(action_spec).__name__}")
        self.spec = action_spec
        self.config = config if config is not None else ScriptedPolicyConfig.default()
        self._task: TaskSpec | None = None

    # --- Policy protocol ----------------------------------------------------------------------
    def reset(self, task: TaskSpec, seed: int) -> None:
        if not task.subgoals:
            raise ValueError(f"task {task.name!r} has no subgoals to plan from")
        cfg = self.config
        self._task = task
        self._rng = np.random.default_rng([int(seed), int(task.task_id)])
        self.confusion = float(self._rng.beta(cfg.confusion_a, cfg.confusion_b))
        angle = self._rng.uniform(0.0, 2.0 * np.pi)
        scale = self.confusion
        if cfg.offset_independent:  # its own stream: the main one (jerk, noise) stays the default's
            scale = float(
                np.random.default_rng([int(seed), int(task.task_id), 1]).beta(
                    cfg.confusion_a, cfg.confusion_b
                )
            )
        self.offset_confusion = scale
        self.offset = cfg.grasp_offset * scale * np.array([np.cos(angle), np.sin(angle)])
        self._wobble_dir = self._unit3()
        self._wobble_phase = self._rng.uniform(0.0, 2.0 * np.pi)
        self._goal_idx = 0
        self._moves: list[Move] = []
        self._move_steps = 0
        self._retries = 0
        self._lift_ref = 0.0
        self._steps = 0
        self._home_quat: np.ndarray | None = None
        self._drift = np.zeros(3)
        self._nominal: np.ndarray | None = None  # open_loop_grasp: where it believes the hand is
        self.finished = False  # the plan believes the task is done

    def act(self, obs: Observation) -> np.ndarray:
        if self._task is None:
            raise RuntimeError("call reset(task, seed) before act()")
        if self._home_quat is None:
            self._home_quat = quat_normalize(obs.eef_quat)  # the plan keeps the starting orientation
        move = self._current_move(obs)
        if move is None:
            action = self._post_success(obs)
        else:
            action = self._servo(obs, move)
        self._steps += 1
        return np.clip(action, self.spec.low, self.spec.high)

    def get_state(self) -> dict:
        """The episode's plan, counters and RNG (everything but the fixed spec and config)."""
        if self._task is None:
            raise RuntimeError("call reset(task, seed) before get_state()")
        return copy.deepcopy({k: v for k, v in vars(self).items() if k not in _FIXED})

    def set_state(self, state: dict) -> None:
        vars(self).update(copy.deepcopy(state))

    # --- planning -----------------------------------------------------------------------------
    def _current_move(self, obs: Observation) -> Move | None:
        while True:
            if not self._moves:
                if self._goal_idx >= len(self._task.subgoals):
                    self.finished = True
                    return None
                goal = self._task.subgoals[self._goal_idx]
                self._moves = plan(goal, obs, self.offset, self.config.drawer_travel)
                self._move_steps = 0
            move = self._moves[0]
            if move.holding and not held(obs, move.holding):
                self._retry(obs)  # dropped it: start the subgoal over (or give up on it)
                continue
            if not self._move_done(obs, move):
                return move
            if move.check_lift and obs.privileged[f"{move.check_lift}_pos"][2] < self._lift_ref + 0.03:
                self._retry(obs)
                continue
            self._moves.pop(0)
            self._move_steps = 0
            if self._moves and self._moves[0].check_lift:
                self._lift_ref = float(obs.privileged[f"{self._moves[0].check_lift}_pos"][2])
            if not self._moves:
                self._goal_idx += 1

    def _move_done(self, obs: Observation, move: Move) -> bool:
        if self._move_steps >= move.max_steps:
            return True
        if self._move_steps < move.min_steps:
            return False
        if move.done is not None and move.done(obs):
            return True
        return bool(np.linalg.norm(move.target(obs) - self._hand(obs, move)) < move.tol)

    def _hand(self, obs: Observation, move: Move) -> np.ndarray:
        """Where the hand is taken to be: observed, or under `open_loop_grasp` during the approach
        and descent to a grasp point, dead-reckoned from the commands since the approach began."""
        if not (self.config.open_loop_grasp and move.name in _OPEN_LOOP_MOVES):
            self._nominal = None
            return obs.eef_pos
        if self._nominal is None:
            self._nominal = np.asarray(obs.eef_pos, dtype=np.float64).copy()
        return self._nominal

    def _retry(self, obs: Observation) -> None:
        self._moves = []
        if self._retries >= self.config.max_retries:
            self._goal_idx += 1  # give up on this subgoal, as a policy that moves on would
            self._retries = 0
        else:
            self._retries += 1

    # --- acting -------------------------------------------------------------------------------
    def _servo(self, obs: Observation, move: Move) -> np.ndarray:
        cfg, c = self.config, self.confusion
        self._move_steps += 1
        here = self._hand(obs, move)
        err = move.target(obs) - here
        lin = np.clip(cfg.gain * err / self.spec.pos_scale, -move.speed, move.speed)
        if cfg.hesitation > 0 and np.linalg.norm(err) < cfg.hesitation_radius:
            wobble = np.sin(0.9 * self._steps + self._wobble_phase)  # ~7-step period oscillation
            lin = lin + cfg.hesitation * c * wobble * self._wobble_dir
        std = cfg.action_noise * c + (cfg.early_jerk * c if self._steps < cfg.early_steps else 0.0)
        if std > 0:
            lin = lin + self._rng.normal(0.0, std, 3)
        if self._nominal is not None:  # dead reckoning on what it commands (as clipped by the env)
            self._nominal = here + self.spec.pos_scale * np.clip(lin, self.spec.low[:3], self.spec.high[:3])
        return np.concatenate([lin, self._hold_orientation(obs), [move.grip]])

    def _hold_orientation(self, obs: Observation) -> np.ndarray:
        rot = quat_log(quat_multiply(self._home_quat, quat_conjugate(quat_normalize(obs.eef_quat))))
        return np.clip(min(self.config.gain, 1.0) * rot / self.spec.rot_scale, -1.0, 1.0)

    def _post_success(self, obs: Observation) -> np.ndarray:
        mode = self.config.post_success
        if mode == "regrasp":
            # Not knowing it is done: go back to the last subgoal's object and do it again.
            self._goal_idx = len(self._task.subgoals) - 1
            self.finished = False
            move = self._current_move(obs)
            return self._servo(obs, move) if move is not None else np.zeros(7)
        lin = np.zeros(3)
        if mode == "drift":
            self._drift = 0.9 * self._drift + 0.1 * self._rng.normal(0.0, 1.0, 3)
            lin = self.config.drift_speed * self._drift / max(np.linalg.norm(self._drift), 1e-6)
        return np.concatenate([lin, self._hold_orientation(obs), [OPEN]])

    def _unit3(self) -> np.ndarray:
        v = self._rng.normal(0.0, 1.0, 3)
        return v / np.linalg.norm(v)


__all__ = ["CLOSE", "OPEN", "POST_SUCCESS", "ScriptedPolicy", "ScriptedPolicyConfig"]
