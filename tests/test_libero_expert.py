"""The scripted LIBERO expert's geometry (hand room, carry heights, placing by origins) on synthetic
state, its grasp waiting for the fingers, and one real LIBERO episode it used to fail."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.optimize import linprog

from sct_core.envs.base import ActionSpec, Observation, Subgoal, TaskSpec
from sct_core.policies.libero_clearance import HAND_LOW, any_overlap, boxes_overlap, hand_box
from sct_core.policies.libero_heights import CARRY_MARGIN, MIN_LIFT, carry_height, hand_floor, path_top
from sct_core.policies.scripted import ScriptedPolicyConfig
from sct_core.policies.scripted_libero import (
    GRASP_MAX_STEPS,
    LiberoScriptedPolicy,
    finger_axis,
    origins_in_xy,
    rim_plan,
)
from sct_core.policies.scripted_plans import LIFT
from sct_core.rotations import quat_to_matrix

HAND_DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # LIBERO's start: 180 deg about x, fingers along world y
TABLE = 0.9


def _obs(privileged: dict, eef_pos=(0.0, -0.2, 1.1), gripper: float = 1.0) -> Observation:
    return Observation(
        images={},
        eef_pos=np.asarray(eef_pos, dtype=float),
        eef_quat=HAND_DOWN,
        gripper=gripper,
        instruction="",
        step=0,
        sim_time=0.0,
        privileged={k: np.asarray(v, dtype=float) for k, v in privileged.items()},
    )


def _task() -> TaskSpec:
    return TaskSpec(
        "libero_spatial", 0, "t", "put the bowl on the plate", 220, 50, (Subgoal("on", ("bowl", "plate")),)
    )


def _box(centre, half, rot=None) -> np.ndarray:
    rot = np.eye(3) if rot is None else np.asarray(rot, float)
    return np.concatenate([np.asarray(centre, float), rot.ravel(), np.asarray(half, float)])


def _with(name: str, box: np.ndarray) -> dict:
    """The privileged keys of one more body made of the single geom `box`."""
    return {f"{name}_pos": box[:3], f"{name}_half_size": box[12:], f"{name}_boxes": [box]}


def _scene(**extra) -> dict:
    """A bowl (11 cm, wider than the gripper) at (0.1, 0.2) and a plate 30 cm further along x."""
    r = 0.054
    scene = {
        "bowl_pos": [0.1, 0.2, TABLE + 0.025],
        "bowl_half_size": [r, r, 0.025],
        "bowl_origin": [0.1, 0.2, TABLE],
        "bowl_boxes": [_box([0.1, 0.2, TABLE + 0.025], [r, r, 0.025])],
        "plate_pos": [0.4, 0.2, TABLE + 0.01],
        "plate_half_size": [0.08, 0.08, 0.01],
        "plate_origin": [0.4, 0.2, TABLE],
        "plate_boxes": [_box([0.4, 0.2, TABLE + 0.01], [0.08, 0.08, 0.01])],
        "table_z": [TABLE],
    }
    scene.update(extra)
    return scene


# --- oriented boxes: the separating axis test against a linear program --------------------------


def _rotation(q) -> np.ndarray:
    q = np.asarray(q, float)
    return quat_to_matrix(q / np.linalg.norm(q))


def _lp_intersect(a: np.ndarray, b: np.ndarray, grow: float) -> bool:
    """Independent reference: is there a point inside both boxes (a grown by `grow`)? A linear
    feasibility problem |R^T (x - c)| <= h for both boxes."""
    rows, bounds = [], []
    for box, extra in ((a, grow), (b, 0.0)):
        rot, c, h = box[3:12].reshape(3, 3), box[:3], box[12:] + extra
        for k in range(3):
            axis = rot[:, k]
            rows += [axis, -axis]
            bounds += [h[k] + axis @ c, h[k] - axis @ c]
    res = linprog(np.zeros(3), A_ub=np.array(rows), b_ub=np.array(bounds), bounds=[(None, None)] * 3)
    return res.status == 0


quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1)
vec = st.lists(st.floats(-0.2, 0.2), min_size=3, max_size=3)
halves = st.lists(st.floats(0.005, 0.12), min_size=3, max_size=3)


@given(quats, vec, halves, quats, vec, halves, st.sampled_from([0.0, 0.01]))
def test_box_overlap_matches_a_linear_program(qa, ca, ha, qb, cb, hb, grow):
    a, b = _box(ca, ha, _rotation(qa)), _box(cb, hb, _rotation(qb))
    expected = _lp_intersect(a, b, grow)
    assert boxes_overlap(a, b, grow) == expected
    # the batched form: one hand against several boxes, true iff any pair intersects
    far = _box([5.0, 5.0, 5.0], [0.01, 0.01, 0.01])
    assert any_overlap(a[None], np.stack([far, b]), grow) == expected


def test_hand_box_sits_above_the_grip_site_along_the_finger_axis():
    box = hand_box(np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0]))
    # a thin post 9 cm along the finger axis at hand height is hit, one 9 cm across is not
    along, across = (
        _box([0.0, 0.09, 1.07], [0.005, 0.005, 0.01]),
        _box([0.09, 0.0, 1.07], [0.005, 0.005, 0.01]),
    )
    assert boxes_overlap(box, along) and not boxes_overlap(box, across)
    # and nothing below the hand's underside (the fingers' own room is checked separately)
    below = _box([0.0, 0.09, 1.0 + HAND_LOW - 0.01], [0.005, 0.005, 0.005])
    assert not boxes_overlap(box, below)


# --- the rim grasp keeps the hand off a tall fixture --------------------------------------------


def test_rim_grasp_turns_the_hand_away_from_a_cabinet_wall():
    """A 25 cm wall 9 cm beyond the near rim along the finger axis: the fingers have room, but the
    hand (10 cm either way along the finger axis) would land on it, so the hand turns."""
    wall = _box([0.1, 0.2 - 0.054 - 0.09, TABLE + 0.125], [0.2, 0.01, 0.125])
    shifts, yaw = rim_plan(_task(), _obs(_scene(**_with("cabinet", wall))))
    assert yaw != 0.0
    axis = finger_axis(HAND_DOWN, yaw)
    grasp = np.r_[np.array([0.1, 0.2]) + shifts["bowl"], TABLE + 0.025]
    assert not boxes_overlap(hand_box(grasp, axis), wall, 0.01)
    # the same wall only 2 cm tall (below the hand's underside): no turn
    low = _box([0.1, 0.2 - 0.054 - 0.09, TABLE + 0.01], [0.2, 0.01, 0.01])
    _, yaw = rim_plan(_task(), _obs(_scene(**_with("cabinet", low))))
    assert yaw == 0.0


# --- placing by body origins --------------------------------------------------------------------


def test_place_aligns_body_origins_not_box_centres():
    # a bowl hanging tilted: its box centre 3 cm from its origin in x
    obs = _obs(_scene(bowl_pos=[0.13, 0.2, 1.0], bowl_origin=[0.10, 0.21, 0.98]))
    seen = origins_in_xy(obs, ("bowl", "plate"))
    np.testing.assert_allclose(seen.privileged["bowl_pos"], [0.10, 0.21, 1.0])  # height kept
    np.testing.assert_allclose(seen.privileged["plate_pos"], obs.privileged["plate_pos"])
    assert obs.privileged["bowl_pos"][0] == pytest.approx(0.13)  # the original is untouched
    # a region site has no origin key: left as it is
    assert origins_in_xy(obs, ("basket_region",)).privileged == obs.privileged


# --- carry heights ------------------------------------------------------------------------------


def test_path_top_counts_what_the_object_passes_over_not_what_stands_beside():
    on_path = _box([0.25, 0.2, TABLE + 0.04], [0.02, 0.02, 0.04])  # a ramekin between bowl and plate
    beside = _box([0.25, 0.35, TABLE + 0.2], [0.02, 0.02, 0.2])  # a tall post 15 cm to the side
    assert path_top(_obs(_scene(**_with("r", on_path))), "bowl", "plate") == pytest.approx(TABLE + 0.08)
    assert path_top(_obs(_scene(**_with("p", beside))), "bowl", "plate") == (
        pytest.approx(TABLE + 0.02)  # the plate's top
    )


def test_carry_height_adds_the_hang_and_keeps_under_the_plan():
    obs = _obs(_scene(bowl_pos=[0.1, 0.2, 1.0]), eef_pos=(0.1, 0.15, 1.03))  # the bowl's bottom 5.5 cm below
    # over the path's highest top, or high enough above where it started, whichever is higher
    expected = TABLE + 0.02 + CARRY_MARGIN + 0.055
    assert carry_height(obs, "bowl", TABLE + 0.02, TABLE - 0.05, TABLE + LIFT) == pytest.approx(expected)
    on_box = carry_height(obs, "bowl", TABLE + 0.02, TABLE + 0.05, TABLE + LIFT)  # it started on a box
    assert on_box == pytest.approx(TABLE + 0.05 + MIN_LIFT + 0.055)
    assert carry_height(obs, "bowl", TABLE + 0.3, TABLE, TABLE + LIFT) == pytest.approx(TABLE + LIFT)


def test_hand_floor_rises_over_a_fixture_the_hand_would_sweep():
    obs = _obs(_scene())
    start, end, axis = np.array([0.1, 0.15]), np.array([0.4, 0.15]), np.array([0.0, 1.0])
    clear = hand_floor(obs, start, end, axis, "bowl")
    # only the plate (2 cm) is under the hand's path: the hand's underside 2.4 cm over the site
    assert clear < TABLE + 0.03
    post = _box([0.25, 0.15 + 0.08, TABLE + 0.06], [0.01, 0.01, 0.06])  # 8 cm along the finger axis
    blocked = hand_floor(_obs(_scene(**_with("k", post))), start, end, axis, "bowl")
    assert TABLE + 0.12 - HAND_LOW < blocked <= TABLE + 0.12 - HAND_LOW + 0.02


# --- the grasp waits for the fingers ------------------------------------------------------------


def _to_grasp(policy: LiberoScriptedPolicy, scene: dict) -> np.ndarray:
    """Drive the plan to its grasp move: the hand at the hover point, then at the grasp point."""
    policy.reset(_task(), seed=0)
    policy.act(_obs(scene, eef_pos=(0.0, -0.2, 1.2)))  # the first step decides the grasp
    grasp = np.r_[np.array([0.1, 0.2]) + policy._shifts["bowl"], TABLE + 0.025]
    policy.act(_obs(scene, eef_pos=grasp + [0, 0, 0.1]))
    policy.act(_obs(scene, eef_pos=grasp))
    return grasp


def _move(policy) -> str:
    return policy._moves[0].name if policy._moves else "-"


def test_grasp_lasts_while_the_fingers_close_and_ends_once_they_stop():
    spec = ActionSpec(low=-np.ones(7), high=np.ones(7), pos_scale=0.05, rot_scale=0.5, control_dt=0.05)
    policy = LiberoScriptedPolicy(spec, ScriptedPolicyConfig.expert())
    scene = _scene()
    grasp = _to_grasp(policy, scene)
    assert _move(policy) == "grasp"
    # the fingers close slowly (2 % of the opening per step): the plan's 8 steps are not enough
    opening = 1.0
    for _ in range(20):
        opening -= 0.02
        policy.act(_obs(scene, eef_pos=grasp, gripper=opening))
        assert _move(policy) == "grasp"
    # they stop (on the bowl's wall): the grasp ends within a couple of steps, the lift begins
    for _ in range(3):
        policy.act(_obs(scene, eef_pos=grasp, gripper=opening))
    assert _move(policy) == "lift"
    # and a gripper that never stops closing is given up on after GRASP_MAX_STEPS
    grasp = _to_grasp(policy, scene)
    opening, steps = 1.0, 0
    while _move(policy) == "grasp" and steps < 2 * GRASP_MAX_STEPS:
        opening -= 0.015
        policy.act(_obs(scene, eef_pos=grasp, gripper=opening))
        steps += 1
    assert GRASP_MAX_STEPS - 2 <= steps <= GRASP_MAX_STEPS + 1


# --- one real LIBERO episode --------------------------------------------------------------------


def expert_episode(env, policy: LiberoScriptedPolicy, task_id: int, init_state: int) -> tuple[bool, float]:
    """One first-success episode of the expert on a LIBERO env: (goal reached, how far the first
    object to pick rose above where it started at its highest)."""
    spec = env.tasks()[task_id]
    obj = spec.subgoals[0].args[0]
    obs = env.reset(task_id, init_state)
    policy.reset(spec, seed=init_state)
    start_z = peak = float(obs.privileged[f"{obj}_pos"][2])
    for _ in range(spec.max_steps):
        obs = env.step(policy.act(obs))
        peak = max(peak, float(obs.privileged[f"{obj}_pos"][2]))
        if env.goal_holds():
            break
    return env.goal_holds(), peak - start_z


@pytest.mark.libero
@pytest.mark.slow
def test_expert_puts_the_leaning_bowl_from_the_ramekin_on_the_plate():
    """libero_spatial task 5, init state 1: the bowl tips off the ramekin to ~50 deg as the scene
    settles, the rim grasp carries it tilted, and only placing by body origins (what LIBERO's `on`
    tests) puts it within 3 cm of the plate's (at 6ec60ee: 3/10 of states 0-9, this one failed)."""
    pytest.importorskip("libero.libero", reason="needs the [libero] extra")
    from sct_core.envs.factory import make_env

    env = make_env("libero", "spatial", cameras=())
    try:
        policy = LiberoScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
        reached, rise = expert_episode(env, policy, 5, 1)
        assert reached, "the bowl is not on the plate after 220 steps"
        assert rise > 0.03  # carried (the plan's own lift check), not pushed
    finally:
        env.close()
