"""One expert episode of `vla-sct collect`: the scripted stand-in of an env, rolled out from one
(task, init state) until the goal holds, as the arrays a dataset episode stores."""

from __future__ import annotations

import numpy as np

from sct_core.data.schema import CAMERAS
from sct_core.data.writing import resize_like_processor


def expert_policy(env: str, action_spec, config):
    """The scripted stand-in of `env` (LIBERO's adapts it to LIBERO's objects)."""
    if env == "libero":
        from sct_core.policies.scripted_libero import LiberoScriptedPolicy

        return LiberoScriptedPolicy(action_spec, config)
    from sct_core.policies.scripted import ScriptedPolicy

    return ScriptedPolicy(action_spec, config)


def rollout(env, policy, task, init_state: int, seed: int, image_size: int) -> dict | None:
    """One expert episode as arrays (None if it did not succeed within the task's step limit)."""
    obs = env.reset(task.task_id, init_state)
    policy.reset(task, seed)
    images: dict[str, list] = {c: [] for c in CAMERAS}
    state, actions = [], []
    for _ in range(task.max_steps):
        action = np.asarray(policy.act(obs), np.float32)
        state.append(np.r_[obs.eef_pos, obs.eef_quat, obs.gripper].astype(np.float32))
        actions.append(action)
        for cam in CAMERAS:
            images[cam].append(resize_like_processor(obs.images[cam], image_size))
        obs = env.step(action)
        if env.goal_holds():
            return {
                "images": {c: np.stack(v) for c, v in images.items()},
                "state": np.stack(state),
                "action": np.stack(actions),
            }
    return None
