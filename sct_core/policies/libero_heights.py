"""Heights of the scripted LIBERO expert's pick and carry, from the surface under the object and
from what stands between it and its target.

The shared plan (`scripted_plans`) measures its grasp clearance (`table_z + PAD_CLEARANCE`), lift
and carry height (`table_z + LIFT`) from the `table_z` it is told; `scripted_libero` tells it the
values these functions give.
"""

from __future__ import annotations

import numpy as np

from sct_core.envs.base import Observation, TaskSpec
from sct_core.policies.libero_clearance import HAND_ROOM, any_overlap, clearance, hand_box, obstacles
from sct_core.policies.scripted_plans import LIFT, PAD_CLEARANCE

PICK_PLACE = ("on", "in")
ELEVATED_LIFT = 0.12  # carry height above a raised surface the object starts on (m)
FLAT_GRIP = 0.006  # a flat object (a cream cheese box) is grasped at least this far below its top
# the carried object's bottom passes this far over the highest thing near its straight path
CARRY_MARGIN = 0.03
MIN_LIFT = 0.06  # and at least this far above the surface it started on
PATH_SIDE = 0.01  # "near the path": within the object's own half width plus this
PATH_SAMPLES = 40  # points along the path (~1 cm apart over a 40 cm carry)
HAND_STEP = 0.01  # heights tried for the hand's path


def first_pick(task: TaskSpec) -> tuple[str, str] | None:
    """(object, target) of the task's first pick-and-place subgoal, None if it has none."""
    for goal in task.subgoals:
        if goal.predicate in PICK_PLACE and len(goal.args) == 2:
            return goal.args[0], goal.args[1]
    return None


def pick_top(task: TaskSpec, obs: Observation) -> float:
    """Top of the first object to pick (inf when the task picks nothing)."""
    pick = first_pick(task)
    if pick is None:
        return np.inf
    return float(obs.privileged[f"{pick[0]}_pos"][2] + obs.privileged[f"{pick[0]}_half_size"][2])


def start_surface(task: TaskSpec, obs: Observation) -> float:
    """The surface the first object to pick rests on: the table, or the top of whatever it stands
    on (a cabinet, a stove, a cookie box). The plan's grasp clearance and carry height are measured
    from `table_z`, so a bowl on a 25 cm cabinet is otherwise never lifted clear of it."""
    table = float(np.asarray(obs.privileged["table_z"])[0])
    pick = first_pick(task)
    if pick is None:
        return table
    bottom = obs.privileged[f"{pick[0]}_pos"][2] - obs.privileged[f"{pick[0]}_half_size"][2]
    return max(table, float(bottom))


def carry_base(surface: float, table: float, top: float) -> float:
    """The `table_z` to tell the plan, whose grasp clearance (`table_z + PAD_CLEARANCE`) and carry
    height (`table_z + LIFT`) it sets: the surface under the object, except that an object high up
    (on the cabinet) is carried only ELEVATED_LIFT above its surface (the full LIFT there takes the
    hand to the edge of the arm's workspace, where the carry crawls and runs out of steps), and a
    flat object whose `top` is below the plan's pad clearance is grasped FLAT_GRIP below its top
    (the plan's clearance alone closes the fingers above a 1.8 cm box)."""
    base = min(surface, max(surface + ELEVATED_LIFT, table + LIFT) - LIFT)
    return min(base, top - FLAT_GRIP - PAD_CLEARANCE)


def path_top(obs: Observation, obj: str, target: str) -> float:
    """The highest top among the geom boxes (all but `obj`'s; the target's too) that come within
    `obj`'s half width + PATH_SIDE of the straight xy line from `obj` to `target` (each box's
    distance from points along that line at the box's own height); the table's height when none."""
    p = obs.privileged
    start, end = np.asarray(p[f"{obj}_pos"])[:2], np.asarray(p[f"{target}_pos"])[:2]
    side = float(np.max(np.asarray(p[f"{obj}_half_size"])[:2])) + PATH_SIDE
    line = start + np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None] * (end - start)
    top = float(np.asarray(p["table_z"])[0])
    for box in obstacles(obs, obj):
        points = np.c_[line, np.full(len(line), box[2])]
        if clearance(points, [box]) < side:
            world_half_z = float(np.abs(box[3:12].reshape(3, 3)[2]) @ box[12:])
            top = max(top, float(box[2]) + world_half_z)
    return top


def carry_height(obs: Observation, obj: str, over: float, surface: float, plan_height: float) -> float:
    """Where the hand carries `obj`: with the object's bottom CARRY_MARGIN above `over` (the
    `path_top`) and MIN_LIFT above `surface` (where it started; the plan retries a pick that did
    not raise the object 3 cm), given how far the object hangs below the hand now; never higher
    than `plan_height` (the plan's own carry height). The plan's 25 cm above the table took the
    hand to the edge of the arm's reach over a far plate (the elbow straight; spatial task 6 state
    6: the carry crawled and ran out of steps); lower, the arm reaches further, and the lowering
    after it is shorter."""
    p = obs.privileged
    hang = max(float(obs.eef_pos[2] - (p[f"{obj}_pos"][2] - p[f"{obj}_half_size"][2])), 0.0)
    return min(plan_height, max(over + CARRY_MARGIN, surface + MIN_LIFT) + hang)


def hand_floor(obs: Observation, start: np.ndarray, end: np.ndarray, axis: np.ndarray, obj: str) -> float:
    """The lowest grip-site height (in HAND_STEP steps from the table up) at which the hand, fingers
    along `axis`, moves from xy `start` to xy `end` without its box (grown by HAND_ROOM) touching
    any geom box but `obj`'s (inf if none below the table + LIFT does)."""
    table = float(np.asarray(obs.privileged["table_z"])[0])
    boxes = np.asarray(obstacles(obs, obj)).reshape(-1, 15)
    line = start + np.linspace(0.0, 1.0, PATH_SAMPLES // 2)[:, None] * (end - start)
    for z in np.arange(table + HAND_STEP, table + LIFT, HAND_STEP):
        hands = np.asarray([hand_box(np.r_[xy, z], axis) for xy in line])
        if not any_overlap(hands, boxes, HAND_ROOM):
            return float(z)
    return np.inf
