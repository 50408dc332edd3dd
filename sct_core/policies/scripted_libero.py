"""The scripted stand-in adapted to LIBERO's objects: grasp wide objects by their rim.

LIBERO's bowls (~11 cm across) are wider than the Panda gripper opens (8 cm), so the shared plan
of `sct_core.policies.scripted` (grasp at the centre) closes the fingers on the bowl's inside.
This adapter leaves the plan untouched and changes only what it is told: for a pick-and-place
subgoal `("on"|"in", obj, target)` whose object is too wide along the finger axis, it moves the
object's reported centre to a point on its rim (between the fingers' reach) and the target's by the
same vector. The plan then grasps the rim wall and, aligning the shifted points, still sets the
object's real centre over the target's. Heights, sizes and every other key pass through unchanged.

Two more LIBERO facts it accounts for: objects can start on something (a cabinet, a stove, a cookie
box), so the plan's heights are measured from the surface under the object to pick, not from the
table; and fixtures (the wooden cabinet) stand near the objects but are not in the plan, so the
`approach` move first rises to carry height, crosses over at that height and only then lets the
plan descend (the plan's straight diagonal approach otherwise drives the hand into the cabinet).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from sct_core.envs.base import ActionSpec, Observation, TaskSpec
from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig
from sct_core.policies.scripted_plans import LIFT
from sct_core.rotations import quat_to_matrix

GRIP_HALF_WIDTH = 0.036  # objects up to this half width (along the finger axis) fit the 8 cm grip
RIM_INSET = 0.006  # grasp this far inside the outer edge: the middle of a bowl's wall
FINGER_REACH = 0.045  # the outer finger's outer face from the grasp point with the gripper open
# Far-rim grasps fail more often in practice (benchmarks/libero_env.py) and the hand is wider than its
# fingers, so the rim nearer the robot is kept unless its outer finger would land inside something.
FINGER_ROOM = 0.0
PICK_PLACE = ("on", "in")
CROSS_TOL = 0.03  # xy distance to the approach point below which the plan's own descent takes over


def rim_shifts(task: TaskSpec, obs: Observation) -> dict[str, np.ndarray]:
    """Per privileged name, the xy shift that turns a too-wide object's centre into a rim point
    (and its target's centre by the same vector), for the hand orientation in `obs`."""
    # the plan holds the starting hand orientation; Panda fingers close along the hand's y axis
    axis = quat_to_matrix(obs.eef_quat)[:2, 1]
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    shifts: dict[str, np.ndarray] = {}
    for goal in task.subgoals:
        if goal.predicate not in PICK_PLACE or len(goal.args) != 2:
            continue
        obj, target = goal.args
        half = float(np.abs(np.asarray(obs.privileged[f"{obj}_half_size"])[:2]) @ np.abs(axis))
        if half <= GRIP_HALF_WIDTH or obj in shifts:
            continue
        centre = np.asarray(obs.privileged[f"{obj}_pos"])[:2]
        shifts[obj] = _clearer_side(obs, obj, centre, axis, half) * (half - RIM_INSET) * axis
        shifts.setdefault(target, shifts[obj])
    return shifts


def start_surface(task: TaskSpec, obs: Observation) -> float:
    """The surface the first object to pick rests on: the table, or the top of whatever it stands
    on (a cabinet, a stove, a cookie box). The plan's grasp clearance and carry height are measured
    from `table_z`, so a bowl on a 25 cm cabinet is otherwise never lifted clear of it."""
    table = float(np.asarray(obs.privileged["table_z"])[0])
    for goal in task.subgoals:
        if goal.predicate in PICK_PLACE and len(goal.args) == 2:
            obj = goal.args[0]
            bottom = obs.privileged[f"{obj}_pos"][2] - obs.privileged[f"{obj}_half_size"][2]
            return max(table, float(bottom))
    return table


def _box_distance(point: np.ndarray, centre: np.ndarray, half: np.ndarray) -> float:
    """Distance in xy from `point` to an axis-aligned box (0 inside it)."""
    return float(np.linalg.norm(np.maximum(np.abs(point - centre) - half, 0.0)))


def _clearer_side(obs: Observation, obj: str, centre: np.ndarray, axis: np.ndarray, half: float) -> float:
    """+1 or -1 along the finger axis: the rim nearer the hand, unless its outer finger would land
    inside another object's box in `obs.privileged` and the far rim's would not."""
    others = [
        key[: -len("_half_size")]
        for key in obs.privileged
        if key.endswith("_half_size") and key != f"{obj}_half_size"
    ]
    near = 1.0 if (obs.eef_pos[:2] - centre) @ axis >= 0 else -1.0
    room = {}
    for side in (near, -near):
        finger = centre + side * (half - RIM_INSET + FINGER_REACH) * axis
        room[side] = min(
            (
                _box_distance(finger, obs.privileged[f"{o}_pos"][:2], obs.privileged[f"{o}_half_size"][:2])
                for o in others
                if obs.privileged[f"{o}_half_size"][2] > 0.003  # regions are flat: nothing to hit
            ),
            default=np.inf,
        )
    return near if room[near] > FINGER_ROOM or room[-near] <= FINGER_ROOM else -near


def shift_privileged(
    obs: Observation, shifts: dict[str, np.ndarray], table_z: float | None = None
) -> Observation:
    """A copy of `obs` whose `{name}_pos` entries are moved by `shifts[name]` in xy (and whose
    `table_z` is `table_z`, when given)."""
    if not shifts and table_z is None:
        return obs
    privileged = dict(obs.privileged)
    if table_z is not None:
        privileged["table_z"] = np.array([table_z])
    for name, shift in shifts.items():
        pos = np.array(privileged[f"{name}_pos"], dtype=np.float64)
        pos[:2] += shift
        privileged[f"{name}_pos"] = pos
    return replace(obs, privileged=privileged)


class LiberoScriptedPolicy(ScriptedPolicy):
    """`ScriptedPolicy` with rim grasps for objects wider than the gripper (see module docstring)."""

    name = "scripted"

    def __init__(self, action_spec: ActionSpec, config: ScriptedPolicyConfig | None = None):
        super().__init__(action_spec, config)
        self._shifts: dict[str, np.ndarray] | None = None
        self._table_z: float | None = None
        self._safe_z = 0.0

    def reset(self, task: TaskSpec, seed: int) -> None:
        super().reset(task, seed)
        self._shifts = None  # decided on the first observation, then fixed for the episode

    def act(self, obs: Observation) -> np.ndarray:
        if self._task is None:
            raise RuntimeError("call reset(task, seed) before act()")
        if self._shifts is None:
            self._shifts = rim_shifts(self._task, obs)
            self._table_z = start_surface(self._task, obs)
            self._safe_z = max(self._table_z + LIFT, float(obs.eef_pos[2]))
        seen = shift_privileged(obs, self._shifts, self._table_z)
        action = super().act(seen)
        move = self._moves[0] if self._moves else None  # the move this action came from
        if move is not None and move.name == "approach":
            action = self._cross_high(seen, move.target(seen), action)
        return action

    def _cross_high(self, obs: Observation, target: np.ndarray, action: np.ndarray) -> np.ndarray:
        """Rise to the safe height first, cross at it, and leave the last part to the plan."""
        if np.linalg.norm(target[:2] - obs.eef_pos[:2]) < CROSS_TOL:
            return action
        rise = max(self._safe_z, float(target[2])) - float(obs.eef_pos[2])
        out = action.copy()
        out[2] = np.clip(self.config.gain * rise / self.spec.pos_scale, -1.0, 1.0)
        if rise > CROSS_TOL:
            out[:2] = 0.0  # straight up before moving across
        return out
