"""Open-loop probes that characterise the physics (used by the tests and `benchmarks/env.py`)."""

from __future__ import annotations

import numpy as np

from sct_core.envs.tabletop.env import TabletopEnv


def grasp_lift(env: TabletopEnv, offset: np.ndarray, task_id: int = 0, obj: str = "bowl_1") -> float:
    """Descend on `obj` at an xy offset from its centre, close, lift 20 cm: metres the object rose.

    A straight servo with no retries: how well a grasp holds depends on the contact physics only.
    """
    obs = env.reset(task_id, 0)
    start = obs.privileged[f"{obj}_pos"].copy()
    low = float(obs.privileged["table_z"][0]) + 0.024
    goal = np.array([start[0] + offset[0], start[1] + offset[1], low])
    above, lifted = goal + [0, 0, 0.1], goal + [0, 0, 0.2]
    for target, grip, steps in [(above, -1, 30), (goal, -1, 25), (goal, 1, 10), (lifted, 1, 25)]:
        for _ in range(steps):
            a = np.zeros(7)
            a[:3] = np.clip((target - obs.eef_pos) / env.action_spec.pos_scale, -1, 1)
            a[6] = grip
            obs = env.step(a)
    return float(obs.privileged[f"{obj}_pos"][2] - start[2])
