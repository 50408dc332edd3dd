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

from dataclasses import dataclass, replace

import numpy as np

from sct_core.envs.base import ActionSpec, Observation, TaskSpec
from sct_core.policies.libero_clearance import (
    HAND_ROOM,
    boxes_overlap,
    clearance,
    finger_points,
    hand_box,
    obstacles,
)
from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig
from sct_core.policies.scripted_plans import HOVER, LIFT, PAD_CLEARANCE, grasp_point
from sct_core.rotations import quat_multiply, quat_normalize, quat_to_matrix

GRIP_HALF_WIDTH = 0.036  # objects up to this half width (along the finger axis) fit the 8 cm grip
RIM_INSET = 0.006  # grasp this far inside the outer edge: the middle of a bowl's wall
# a finger this close to another body is taken as blocked: the rim nearer the robot with the hand as
# it is is kept unless a finger would land in (or on) something, e.g. a drawer's wall
FINGER_ROOM = 0.008
YAWS = np.radians((0.0, 30.0, -30.0, 60.0, -60.0, 90.0))  # hand turns tried, least first
PICK_PLACE = ("on", "in")
ELEVATED_LIFT = 0.12  # carry height above a raised surface the object starts on (m)
FLAT_GRIP = 0.006  # a flat object (a cream cheese box) is grasped at least this far below its top
STALL_STEPS, STALL_DIST = 6, 0.001  # a descent that moved less than this in that many steps is over
STALLABLE = ("descend", "lower")
CROSS_TOL = 0.03  # xy distance to the approach point below which the plan's own descent takes over
# the grasp lasts while the fingers still close by more than this per step (opening, 0-1), up to
# GRASP_MAX_STEPS: LIBERO's gripper ramps, and the plan's 8 steps leave the fingers ~6 mm short of a
# bowl's 2 mm wall, so the lift starts and they close above the rim (spatial task 2, far rim)
GRIP_SETTLE, GRASP_MAX_STEPS = 0.01, 30


@dataclass(frozen=True)
class Grasp:
    """How a too-wide object is taken: hand yaw about world z (rad) and the rim side along the
    finger axis (+1 / -1), with the xy shift of its centre to that rim point."""

    yaw: float
    side: float
    shift: np.ndarray


def finger_axis(quat: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """Unit xy direction the Panda fingers close along (the hand's y axis), after turning the hand
    by `yaw` about world z."""
    axis = quat_to_matrix(quat)[:2, 1]
    axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * axis[0] - s * axis[1], s * axis[0] + c * axis[1]])


def yawed(quat: np.ndarray, yaw: float) -> np.ndarray:
    """`quat` (wxyz) turned by `yaw` about world z."""
    turn = np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    return quat_normalize(quat_multiply(turn, quat_normalize(quat)))


def pick_top(task: TaskSpec, obs: Observation) -> float:
    """Top of the first object to pick (inf when the task picks nothing)."""
    for goal in task.subgoals:
        if goal.predicate in PICK_PLACE and len(goal.args) == 2:
            obj = goal.args[0]
            return float(obs.privileged[f"{obj}_pos"][2] + obs.privileged[f"{obj}_half_size"][2])
    return np.inf


def extent(obs: Observation, obj: str, axis: np.ndarray) -> tuple[float, float]:
    """How far `obj` reaches from its centre along +`axis` and -`axis` (xy): from its geoms' own
    boxes where the env gives them (a round bowl's world box reaches ~40 % too far diagonally),
    else from its world box."""
    centre = np.asarray(obs.privileged[f"{obj}_pos"])[:2]
    boxes = obs.privileged.get(f"{obj}_boxes")
    if boxes is None:
        half = float(np.abs(np.asarray(obs.privileged[f"{obj}_half_size"])[:2]) @ np.abs(axis))
        return half, half
    reach_plus, reach_minus = 0.0, 0.0
    for box in np.asarray(boxes, np.float64).reshape(-1, 15):
        rot, half = box[3:12].reshape(3, 3), box[12:]
        radius = float(np.abs(axis @ rot[:2]) @ half)  # the box's half extent along the axis
        mid = float((box[:2] - centre) @ axis)
        reach_plus, reach_minus = max(reach_plus, mid + radius), max(reach_minus, radius - mid)
    return reach_plus, reach_minus


def choose_grasp(obs: Observation, obj: str, grasp_z: float) -> Grasp | None:
    """The rim grasp of a too-wide `obj` (None if it fits between the fingers): the first of the
    candidate (side, yaw) pairs, in order of preference (the rim nearer the hand, least turn),
    whose fingers keep FINGER_ROOM from everything else and whose hand, on its way down from the
    hover point, touches nothing (`hand_box`); else the one with a free hand and the most finger
    room."""
    centre = np.asarray(obs.privileged[f"{obj}_pos"])[:2]
    if sum(extent(obs, obj, finger_axis(obs.eef_quat))) / 2 <= GRIP_HALF_WIDTH:
        return None
    boxes = obstacles(obs, obj)
    best: tuple[tuple[bool, float], Grasp] | None = None
    # the near rim with the hand turned before the far rim: far-rim grasps miss more often
    # (spatial task 1: the ramekin blocks the near rim; the far rim's grasp slipped every time)
    for far, yaw in ((f, y) for f in (False, True) for y in YAWS):
        axis = finger_axis(obs.eef_quat, yaw)
        reach = dict(zip((1.0, -1.0), extent(obs, obj, axis), strict=True))
        near = 1.0 if (obs.eef_pos[:2] - centre) @ axis >= 0 else -1.0
        for side in (-near,) if far else (near,):
            shift = side * (reach[side] - RIM_INSET) * axis
            point = np.r_[centre + shift, grasp_z]
            room = clearance(finger_points(point, axis), boxes)
            hand = hand_box(point, axis, above=HOVER)  # the hand from its hover point down
            free = not any(boxes_overlap(hand, box, HAND_ROOM) for box in boxes)
            grasp = Grasp(float(yaw), side, shift)
            if room >= FINGER_ROOM and free:
                return grasp
            if best is None or (free, room) > best[0]:
                best = ((free, room), grasp)
    return best[1]


def rim_plan(task: TaskSpec, obs: Observation) -> tuple[dict[str, np.ndarray], float]:
    """Per privileged name, the xy shift that turns a too-wide object's centre into its rim point
    (`choose_grasp`, at the plan's grasp height) and its target's centre by the same vector; and
    the hand yaw that grasp needs (0 when nothing is too wide)."""
    shifts: dict[str, np.ndarray] = {}
    yaw = 0.0
    for goal in task.subgoals:
        if goal.predicate not in PICK_PLACE or len(goal.args) != 2 or goal.args[0] in shifts:
            continue
        obj, target = goal.args
        seen = shift_privileged(obs, {}, start_surface(task, obs))
        grasp = choose_grasp(obs, obj, float(grasp_point(seen, obj, np.zeros(2))[2]))
        if grasp is not None:
            shifts[obj] = grasp.shift
            shifts.setdefault(target, grasp.shift)
            yaw = grasp.yaw
        break  # the hand turns for the first pick only (the plan holds one orientation)
    return shifts, yaw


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


def carry_base(surface: float, table: float, top: float) -> float:
    """The `table_z` to tell the plan, whose grasp clearance (`table_z + PAD_CLEARANCE`) and carry
    height (`table_z + LIFT`) it sets: the surface under the object, except that an object high up
    (on the cabinet) is carried only ELEVATED_LIFT above its surface (the full LIFT there takes the
    hand to the edge of the arm's workspace, where the carry crawls and runs out of steps), and a
    flat object whose `top` is below the plan's pad clearance is grasped FLAT_GRIP below its top
    (the plan's clearance alone closes the fingers above a 1.8 cm box)."""
    base = min(surface, max(surface + ELEVATED_LIFT, table + LIFT) - LIFT)
    return min(base, top - FLAT_GRIP - PAD_CLEARANCE)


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
        self._recent: list[np.ndarray] = []

    def reset(self, task: TaskSpec, seed: int) -> None:
        super().reset(task, seed)
        self._shifts = None  # decided on the first observation, then fixed for the episode
        self._recent: list[np.ndarray] = []  # hand positions during the current descent
        self._grip_seen: list[float] = []  # gripper openings during the current grasp

    def act(self, obs: Observation) -> np.ndarray:
        if self._task is None:
            raise RuntimeError("call reset(task, seed) before act()")
        if self._shifts is None:
            self._shifts, yaw = rim_plan(self._task, obs)
            self._home_quat = yawed(obs.eef_quat, yaw)  # the plan then holds the turned hand
            self._table_z = carry_base(
                start_surface(self._task, obs), float(obs.privileged["table_z"][0]), pick_top(self._task, obs)
            )
            self._safe_z = max(self._table_z + LIFT, float(obs.eef_pos[2]))
        self._end_stalled_descent(obs)
        self._hold_closing_grasp(obs)
        seen = shift_privileged(obs, self._shifts, self._table_z)
        action = super().act(seen)
        move = self._moves[0] if self._moves else None  # the move this action came from
        if move is not None and move.name == "approach":
            action = self._cross_high(seen, move.target(seen), action)
        return action

    def _end_stalled_descent(self, obs: Observation) -> None:
        """A descent or lowering whose hand has stopped (the fingers rest on the object or a
        surface, or the arm cannot go lower there) counts as arrived, instead of spending the rest
        of its step budget (60 steps) pressing: LIBERO's episodes are short (220 steps)."""
        move = self._moves[0] if self._moves else None
        if move is None or move.name not in STALLABLE:
            self._recent = []
            return
        self._recent = [*self._recent, np.asarray(obs.eef_pos, np.float64).copy()][-(STALL_STEPS + 1) :]
        still = float(np.linalg.norm(self._recent[-1] - self._recent[0])) < STALL_DIST
        if len(self._recent) > STALL_STEPS and still and self._move_steps >= STALL_STEPS:
            self._move_steps = move.max_steps  # the plan's own "gave up waiting" path: next move
            self._recent = []

    def _hold_closing_grasp(self, obs: Observation) -> None:
        """Keep the grasp move going while the fingers are still closing (see GRIP_SETTLE)."""
        move = self._moves[0] if self._moves else None
        if move is None or move.name != "grasp":
            self._grip_seen = []
            return
        self._grip_seen = [*self._grip_seen, float(obs.gripper)]
        closing = len(self._grip_seen) > 1 and self._grip_seen[-2] - self._grip_seen[-1] > GRIP_SETTLE
        if closing and len(self._grip_seen) < GRASP_MAX_STEPS:
            self._move_steps = min(self._move_steps, move.min_steps - 1)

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
