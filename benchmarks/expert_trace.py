"""A per-move trace of one scripted-expert episode (benchmarks/expert.py --trace), for diagnosis.

One line each time the plan's current move changes (and at the end): step, subgoal and move,
retries, the hand, the gripper opening, and for a pick-and-place subgoal the object's box centre,
its body origin, its tilt from upright, and the xy distance between its origin and the target's
(what LIBERO's `on` predicate tests: < 3 cm, plus contact and the object not below the target).
With `frames`, an agentview PNG at each move change.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sct_core.rotations import quat_conjugate, quat_log, quat_multiply, quat_normalize, quat_to_matrix


def _fmt(v) -> str:
    return "(" + ", ".join(f"{x:+.3f}" for x in np.asarray(v, np.float64)) + ")"


def _tilt_deg(quat) -> float:
    """Angle (degrees) between the body's z axis and the world's."""
    return float(np.degrees(np.arccos(np.clip(quat_to_matrix(np.asarray(quat))[2, 2], -1.0, 1.0))))


def _line(step: int, label: str, policy, obs) -> str:
    goal_idx = min(policy._goal_idx, len(policy._task.subgoals) - 1)
    goal = policy._task.subgoals[goal_idx]
    turn = quat_log(quat_multiply(policy._home_quat, quat_conjugate(quat_normalize(obs.eef_quat))))
    text = (
        f"  t={step:3d} {label:<10} retries={policy._retries} hand={_fmt(obs.eef_pos)}"
        f" off-orientation={np.degrees(np.linalg.norm(turn)):.0f}deg grip={obs.gripper:.2f}"
    )
    if goal.predicate in ("on", "in") and len(goal.args) == 2:
        obj, target = goal.args
        p = obs.privileged
        origin = {n: p.get(f"{n}_origin", p[f"{n}_pos"]) for n in (obj, target)}  # embedded: no origin
        gap = np.linalg.norm(origin[obj][:2] - origin[target][:2])
        text += (
            f" {obj}: box={_fmt(p[f'{obj}_pos'])} origin={_fmt(origin[obj])}"
            f" tilt={_tilt_deg(p[f'{obj}_quat']):.0f}deg | origin xy gap to {target}={gap:.3f}"
            f" dz={origin[obj][2] - origin[target][2]:+.3f}"
        )
    return text


def _move_label(policy) -> str:
    if policy.finished:
        return "done"
    return policy._moves[0].name if policy._moves else "-"


def traced_episode(env, policy, task, init_state: int, seed: int, frames: str = "") -> tuple[bool, int]:
    """`run_episode` with a line per move change (first-success protocol)."""
    obs = env.reset(task.task_id, init_state)
    policy.reset(task, seed)
    out = Path(frames) if frames else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    label = ""
    print(f"{task.name} init state {init_state}:")
    for t in range(task.max_steps):
        action = policy.act(obs)
        now = _move_label(policy)
        if now != label:
            print(_line(t, now, policy, obs), flush=True)
            if out is not None:
                _save(env, out / f"task{task.task_id}_s{init_state}_t{t:03d}_{now}.png")
            label = now
        obs = env.step(action)
        if env.goal_holds():
            print(_line(t + 1, "SUCCESS", policy, obs))
            return True, t + 1
    print(_line(task.max_steps, "TIMEOUT", policy, obs))
    if out is not None:
        _save(env, out / f"task{task.task_id}_s{init_state}_end.png")
    return False, task.max_steps


def _save(env, path: Path) -> None:
    from PIL import Image

    Image.fromarray(np.asarray(env.render("agentview"))).save(path)
