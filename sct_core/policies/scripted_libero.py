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

And four more (docs/libero.md lists what each fixed): the rim grasp's hand must clear every geom
box on its way down (`libero_clearance`); the grasp lasts until the fingers stop closing (LIBERO's
gripper ramps); while placing, the object and target are aligned by their body origins (what
LIBERO's `on`/`in` test), not their box centres; and the lift and carry go only as high as the
path needs (`libero_heights`), never above the plan's own carry height.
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
from sct_core.policies.libero_heights import (
    carry_base,
    carry_height,
    first_pick,
    hand_floor,
    path_top,
    pick_top,
    start_surface,
)
from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig
from sct_core.policies.scripted_plans import HOVER, LIFT, grasp_point
from sct_core.rotations import quat_multiply, quat_normalize, quat_to_matrix

GRIP_HALF_WIDTH = 0.036  # objects up to this half width (along the finger axis) fit the 8 cm grip
RIM_INSET = 0.006  # grasp this far inside the outer edge: the middle of a bowl's wall
# a finger this close to another body is taken as blocked: the rim nearer the robot with the hand as
# it is is kept unless a finger would land in (or on) something, e.g. a drawer's wall
FINGER_ROOM = 0.008
YAWS = np.radians((0.0, 30.0, -30.0, 60.0, -60.0, 90.0))  # hand turns tried, least first
STALL_STEPS, STALL_DIST = 6, 0.001  # a descent that moved less than this in that many steps is over
STALLABLE = ("descend", "lower")
CROSS_TOL = 0.03  # xy distance to the approach point below which the plan's own descent takes over
# the grasp lasts while the fingers still close by more than this per step (opening, 0-1), up to
# GRASP_MAX_STEPS: LIBERO's gripper ramps, and the plan's 8 steps leave the fingers ~6 mm short of a
# bowl's 2 mm wall, so the lift starts and they close above the rim (spatial task 2, far rim)
GRIP_SETTLE, GRASP_MAX_STEPS = 0.01, 30
# while placing, the object's and the target's xy are their body origins, the points LIBERO's `on`
# and `in` test (< 3 cm apart): a bowl held by its rim hangs tilted up to ~50 deg (it starts leaning
# off the ramekin: spatial task 5), where its box centre is ~3 cm from its origin
PLACE_MOVES = ("carry", "lower", "release", "retreat")
CARRY_MOVES = ("lift", "carry")  # the moves whose height `carry_height` sets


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
    pick = first_pick(task)  # the hand turns for the first pick only (the plan holds one orientation)
    if pick is None:
        return {}, 0.0
    obj, target = pick
    seen = shift_privileged(obs, {}, start_surface(task, obs))
    grasp = choose_grasp(obs, obj, float(grasp_point(seen, obj, np.zeros(2))[2]))
    if grasp is None:
        return {}, 0.0
    return {obj: grasp.shift, target: grasp.shift}, grasp.yaw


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


def origins_in_xy(obs: Observation, names) -> Observation:
    """A copy of `obs` in which each of `names` with a body origin has that origin's xy as its
    `{name}_pos` xy (height and size unchanged)."""
    privileged = dict(obs.privileged)
    for name in names:
        if f"{name}_origin" in privileged:
            pos = np.array(privileged[f"{name}_pos"], dtype=np.float64)
            pos[:2] = np.asarray(privileged[f"{name}_origin"])[:2]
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
        self._path_top: float | None = None  # see `carry_height`
        self._hand_floor = np.inf  # the lowest height the hand can carry at (`hand_floor`)
        self._surface = 0.0  # what the object to pick starts on (`start_surface`)
        self._recent: list[np.ndarray] = []

    def reset(self, task: TaskSpec, seed: int) -> None:
        super().reset(task, seed)
        self._shifts = None  # decided on the first observation, then fixed for the episode
        self._path_top, self._hand_floor = None, np.inf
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
            pick = first_pick(self._task)
            if pick is not None:
                obj, target = pick
                shift = self._shifts.get(obj, np.zeros(2))
                start, end = (np.asarray(obs.privileged[f"{n}_pos"])[:2] + shift for n in pick)
                self._path_top = path_top(obs, obj, target)
                self._surface = start_surface(self._task, obs)
                self._hand_floor = hand_floor(obs, start, end, finger_axis(self._home_quat), obj)
        self._end_stalled_descent(obs)
        self._hold_closing_grasp(obs)
        move = self._moves[0] if self._moves else None
        view = obs
        if move is not None and move.name in PLACE_MOVES:
            view = origins_in_xy(obs, self._task.subgoals[self._goal_idx].args)
        table_z = self._table_z
        if move is not None and move.name in CARRY_MOVES and self._path_top is not None:
            obj = first_pick(self._task)[0]
            low = carry_height(obs, obj, self._path_top, self._surface, self._table_z + LIFT)
            table_z = min(self._table_z + LIFT, max(low, self._hand_floor)) - LIFT
        seen = shift_privileged(view, self._shifts, table_z)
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
