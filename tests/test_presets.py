"""The stand-in's test-subject presets: `decoupled` draws its grasp offset independently of the
confusion behind its early jerk; `open-loop` dead-reckons the approach, so a hand displacement is
kept instead of servoed away."""

from __future__ import annotations

import numpy as np
import pytest

from sct_core.envs.factory import make_env
from sct_core.policies.factory import SCRIPTED_PRESETS, make_policy
from sct_core.policies.scripted import ScriptedPolicyConfig
from sct_core.policies.spec import PolicySpec


@pytest.fixture(scope="module")
def env():
    env = make_env("embedded", "spatial", image_size=32, cameras=("agentview",))
    yield env
    env.close()


def test_presets_are_selectable(env):
    assert {"decoupled", "open-loop"} <= set(SCRIPTED_PRESETS)
    for preset in ("decoupled", "open-loop"):
        kw = PolicySpec(preset=preset).kwargs("spatial")
        assert (
            make_policy("scripted", env.action_spec, **kw).config
            == getattr(ScriptedPolicyConfig, preset.replace("-", "_"))()
        )


def test_decoupled_offset_is_independent_of_the_jerk_confusion(env):
    task = env.tasks()[0]
    default = make_policy("scripted", env.action_spec)
    decoupled = make_policy("scripted", env.action_spec, preset="decoupled")
    pairs = []
    for seed in range(200):
        default.reset(task, seed)
        decoupled.reset(task, seed)
        assert decoupled.confusion == default.confusion  # same jerk and noise stream
        assert default.offset_confusion == default.confusion
        pairs.append((decoupled.confusion, decoupled.offset_confusion))
    a, b = np.array(pairs).T
    assert abs(np.corrcoef(a, b)[0, 1]) < 0.2


def test_open_loop_keeps_a_displacement_of_the_hand(env):
    task = env.tasks()[0]
    obs = env.reset(task.task_id, 0)
    pushed = type(obs)(**{**vars(obs), "eef_pos": obs.eef_pos + np.array([0.03, 0.0, 0.0])})

    def first_moves(config, o, steps=5):
        pol = make_policy("scripted", env.action_spec, config=config)
        pol.reset(task, 0)
        return np.array([pol.act(obs if t == 0 else o) for t in range(steps)])

    closed = ScriptedPolicyConfig.expert()
    opened = ScriptedPolicyConfig(open_loop_grasp=True)
    # closed loop servoes a 3 cm push of the hand back; open loop does not see it on the way down
    assert not np.allclose(first_moves(closed, obs), first_moves(closed, pushed))
    np.testing.assert_array_equal(first_moves(opened, obs), first_moves(opened, pushed))
