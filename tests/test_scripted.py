"""The scripted stand-in policy: config validation, the clean expert, seeded knobs, post-success."""

import numpy as np
import pytest

from sct_core.envs.base import Observation
from sct_core.envs.tabletop import SUITE_NAMES, TabletopEnv
from sct_core.policies.base import Policy
from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig


def rollout(env, policy, task, init_state, seed, steps=None, stop_at_success=True):
    """Reset both, then act/step; returns (success step or None, eef positions, actions, last obs)."""
    obs = env.reset(task.task_id, init_state)
    policy.reset(task, seed)
    eef, actions, first = [obs.eef_pos], [], None
    for t in range(steps or task.max_steps):
        a = policy.act(obs)
        obs = env.step(a)
        eef.append(obs.eef_pos)
        actions.append(a)
        if first is None and env.goal_holds():
            first = t + 1
            if stop_at_success:
                break
    return first, np.array(eef), np.array(actions), obs


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"grasp_offset": -0.01}, "grasp_offset"),
        ({"action_noise": float("nan")}, "action_noise"),
        ({"post_success": "dance"}, "post_success"),
        ({"early_steps": 2.5}, "early_steps"),
        ({"confusion_a": 0.0}, "confusion_a"),
        ({"max_retries": -1}, "max_retries"),
    ],
)
def test_config_rejects_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ScriptedPolicyConfig(**kwargs)


def test_presets():
    e, d = ScriptedPolicyConfig.expert(), ScriptedPolicyConfig.default()
    assert e.grasp_offset == e.action_noise == e.early_jerk == e.hesitation == 0
    assert e.post_success == "hold"
    assert d.grasp_offset > 0 and d.action_noise > 0 and d.hesitation > 0 and d.post_success != "hold"


def test_protocol_and_errors():
    env = TabletopEnv("spatial", cameras=())
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
    assert isinstance(policy, Policy) and policy.name == "scripted"
    obs = env.reset(0, 0)
    with pytest.raises(RuntimeError, match="reset"):
        policy.act(obs)
    with pytest.raises(ValueError, match="action_spec"):
        ScriptedPolicy("not a spec")
    policy.reset(env.tasks()[0], 0)
    bare = Observation({}, obs.eef_pos, obs.eef_quat, 1.0, "", 0, 0.0, privileged={})
    with pytest.raises(KeyError, match="bowl_1_pos"):
        policy.act(bare)
    env.close()


@pytest.mark.parametrize("suite", SUITE_NAMES)
def test_clean_expert_solves_every_task(suite):
    env = TabletopEnv(suite, cameras=())
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
    for task in env.tasks():
        k = (7 * task.task_id) % task.num_init_states  # a different init state per task
        first, _, actions, _ = rollout(env, policy, task, k, seed=k)
        assert first is not None, f"expert failed {suite}/{task.name} init state {k}"
        assert np.all(np.abs(actions) <= 1.0)
    assert env.clipped_actions == 0
    env.close()


def test_same_seed_same_trajectory_other_seed_differs():
    env = TabletopEnv("spatial", cameras=())
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.default())
    task = env.tasks()[1]
    _, e1, a1, _ = rollout(env, policy, task, 2, seed=5, steps=40, stop_at_success=False)
    _, e2, a2, _ = rollout(env, policy, task, 2, seed=5, steps=40, stop_at_success=False)
    _, _, a3, _ = rollout(env, policy, task, 2, seed=6, steps=40, stop_at_success=False)
    np.testing.assert_array_equal(a1, a2)
    np.testing.assert_array_equal(e1, e2)
    assert not np.array_equal(a1, a3)
    env.close()


def test_grasp_offset_follows_the_confusion_latent():
    env = TabletopEnv("goal", cameras=())
    spec, task = env.action_spec, env.tasks()[2]
    env.close()
    cfg = ScriptedPolicyConfig.default()
    p = ScriptedPolicy(spec, cfg)
    for seed in range(20):
        p.reset(task, seed)
        assert 0.0 <= p.confusion <= 1.0
        assert np.linalg.norm(p.offset) == pytest.approx(cfg.grasp_offset * p.confusion)
    expert = ScriptedPolicy(spec, ScriptedPolicyConfig.expert())
    expert.reset(task, 3)
    np.testing.assert_array_equal(expert.offset, 0.0)


def _rank_corr(x, y):
    rx, ry = np.argsort(np.argsort(x)), np.argsort(np.argsort(y))
    return float(np.corrcoef(rx, ry)[0, 1])


def test_large_offset_episodes_move_jerkily_early():
    """The modelling choice: confused episodes (large grasp offset) have rough early motion."""
    env = TabletopEnv("spatial", cameras=())
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.default())
    task = env.tasks()[0]
    offsets, jerks = [], []
    for seed in range(10):
        _, eef, _, _ = rollout(env, policy, task, seed, seed=seed, steps=25, stop_at_success=False)
        offsets.append(np.linalg.norm(policy.offset))
        jerks.append(np.linalg.norm(np.diff(eef, n=3, axis=0), axis=1).mean())
    assert _rank_corr(offsets, jerks) > 0.6, (offsets, jerks)
    env.close()


def _continue(env, policy, obs, steps):
    holds, eef = [], []
    for _ in range(steps):
        obs = env.step(policy.act(obs))
        holds.append(env.goal_holds())
        eef.append(obs.eef_pos)
    return np.array(holds), np.array(eef)


@pytest.mark.parametrize("mode", ["hold", "regrasp", "drift"])
def test_post_success_behaviour(mode):
    env = TabletopEnv("spatial", cameras=())
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig(post_success=mode))
    task = env.tasks()[0]
    first, _, _, obs = rollout(env, policy, task, 0, seed=0)
    assert first is not None
    holds, eef = _continue(env, policy, obs, 80)
    travel = np.linalg.norm(eef[-1] - eef[0])
    if mode == "hold":
        assert holds[-20:].all()  # releases, retreats and stays: the success stands
        assert np.linalg.norm(eef[-1] - eef[-10]) < 0.005
    elif mode == "regrasp":
        assert not holds.all()  # picks the bowl up again: a success undone
    else:
        assert travel > 0.05
    env.close()
