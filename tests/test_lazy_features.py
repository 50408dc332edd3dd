"""SCT's feature v on demand (issue 22): the controller computes v only where a module reads it and
the memory only for a successful episode's stored steps, and everything an episode gives is bit for
bit what computing v at every step gave: outcomes, executed actions, the memory delta (features,
actions, success images), forks included; frames nobody else reads are not drawn."""

from __future__ import annotations

import copy
import dataclasses
import pickle
from collections import Counter

import numpy as np
import pytest
from test_render_on_demand import CAMERAS, ProbeEnv

from sct_core.controller import SCTController
from sct_core.envs.tabletop.env import TabletopEnv
from sct_core.episode_memory import ALL_PARTS, MemoryParts
from sct_core.features import ImageFeatures, LazyFeature, PolicyFeatures, feature_of
from sct_core.memory import ExperienceMemory
from sct_core.policies.spec import PolicySpec
from sct_core.records import episode_seed
from sct_core.runner import Episode
from sct_core.stack import RunSpec, build_stack

ROWS = ("none", "all", "grasp-knn")
TASK, INIT, WARM = 0, 1, 5  # the tiny VLA and the scripted stand-in succeed on task 0 in 48-77 steps


class EagerFeatures:
    """The extractor as the controller used it before v on demand: without `at_hand`, so v is
    computed at every step, when the step is decided."""

    def __init__(self, inner) -> None:
        self.inner, self.dim = inner, inner.dim
        self.calls = 0

    def __call__(self, obs):
        self.calls += 1
        return self.inner(obs)


def _stack(policy: str, env=None):
    spec = RunSpec(suite="spatial", record="none", cameras=CAMERAS, policy=PolicySpec(name=policy))
    return build_stack(spec, env=env)


@pytest.fixture(scope="module", params=["scripted", "tinyvla"])
def stack(request):
    with _stack(request.param) as s:
        yield s


def _controller(stack, row: str, memory: ExperienceMemory, eager: bool) -> SCTController:
    cfg = stack.spec.replace(modules=row).controller_config()
    cfg = dataclasses.replace(cfg, quality_threshold=1.0)  # module A's gate opens when its window fills
    features = EagerFeatures(stack.features) if eager else stack.features
    return SCTController(cfg, memory, features, stack.env.action_spec)


def _run(stack, row, memory, eager, init=INIT, max_steps=None, on_end=lambda episode: None):
    """One episode: its result, per step (policy action, executed action, stop), every executed
    step's v (read after the episode) and its memory delta; `on_end(episode)` is called as it ends."""
    controller = _controller(stack, row, memory, eager)
    seed = episode_seed("spatial", TASK, init, 0)
    episode = Episode(stack.env, stack.policy, controller, TASK, init, seed, max_steps=max_steps)
    result = episode.run()
    on_end(episode)
    if eager:
        assert controller.features.calls == len(episode.records)  # v at every step, as before
    delta = episode.memory_delta()  # before the next episode, as eval jobs and the app call it
    feats = episode._trail.feats
    actions = [(r.original_action, r.final_action, r.stop) for r in episode.records]
    return result, actions, feats, delta


def _same_memory(a: ExperienceMemory, b: ExperienceMemory, key: str) -> None:
    assert a.num_steps(key) == b.num_steps(key) and a.num_images(key) == b.num_images(key)
    for part in ("features", "actions", "success_images"):
        x, y = getattr(a, part)(key), getattr(b, part)(key)
        assert x.dtype == y.dtype and np.array_equal(x, y), part


def _same_episode(lazy, eager, key: str) -> None:
    (r1, a1, f1, d1), (r2, a2, f2, d2) = lazy, eager
    assert r1.error == "" and r2.error == ""
    fields = ("outcome", "steps", "self_stopped", "gate_activated", "perturbed_steps")
    assert [getattr(r1, f) for f in fields] == [getattr(r2, f) for f in fields]
    assert len(a1) == len(a2) and len(f1) == len(f2) == r1.steps
    for t, ((o1, e1, s1), (o2, e2, s2)) in enumerate(zip(a1, a2, strict=True)):
        assert np.array_equal(o1, o2) and np.array_equal(e1, e2) and s1 == s2, f"step {t}"
    for t, (v1, v2) in enumerate(zip(f1, f2, strict=True)):
        assert v1.dtype == v2.dtype == np.float32 and np.array_equal(v1, v2), f"v of step {t}"
    _same_memory(d1, d2, key)


@pytest.fixture(scope="module")
def memory(stack):
    """The memory the rows read: a bare successful episode of another initial state (eager v)."""
    result, _, _, delta = _run(stack, "none", ExperienceMemory(), eager=True, init=WARM)
    assert result.outcome == "success" and delta.num_steps(stack.task(TASK).key) > 0
    return delta


@pytest.mark.parametrize("row", ROWS)
def test_episodes_with_v_on_demand_are_those_with_v_at_every_step_bit_for_bit(stack, memory, row):
    key = stack.task(TASK).key
    lazy = _run(stack, row, memory, eager=False)
    eager = _run(stack, row, memory, eager=True)
    _same_episode(lazy, eager, key)
    result, _, _, delta = lazy
    assert result.outcome == "success" and delta.num_steps(key) > 0  # the memory delta was compared
    if row != "none":  # the modules acted, reading v at their steps
        assert result.perturbed_steps > 0


def test_a_failed_bare_tiny_vla_episode_draws_agentview_at_its_query_steps_only():
    env = ProbeEnv("spatial", cameras=CAMERAS)
    with _stack("tinyvla", env=env) as stack:
        at_end, computed = [], []

        def on_end(episode):
            at_end.append(len(env.drawn))
            computed.extend(t for t, v in enumerate(episode._trail.features) if v.computed)

        lazy = _run(stack, "none", ExperienceMemory(), eager=False, max_steps=18, on_end=on_end)
        drawn = list(env.drawn)
        eager = _run(stack, "none", ExperienceMemory(), eager=True, max_steps=18)
    result, actions, _, delta = lazy
    assert result.outcome == "failure" and delta.num_steps(stack.task(TASK).key) == 0
    # in the episode: agentview and wrist at the policy's query steps (every 4th), each once
    queries = list(range(0, len(actions), 4))
    in_episode = drawn[: at_end[0]]
    assert Counter(c for c, _, _ in in_episode) == {"agentview": len(queries), "wrist": len(queries)}
    assert sorted(env.steps_of[s] for c, _, s in in_episode if c == "agentview") == queries
    assert computed == queries  # v of a query step is the one the model call left (taken then)
    # reading every step's v after it (`_run`) drew the other steps' agentview, from their states
    late = drawn[at_end[0] :]
    assert {c for c, _, _ in late} == {"agentview"}
    assert sorted(env.steps_of[s] for _, _, s in late) == sorted(set(range(len(actions))) - set(queries))
    _same_episode(lazy, eager, stack.task(TASK).key)  # and the v computed at every step is the same


def test_bare_scripted_episodes_draw_agentview_only_for_a_successes_memory():
    env = ProbeEnv("spatial", cameras=CAMERAS)
    with _stack("scripted", env=env) as stack:
        key = stack.task(TASK).key
        controller = _controller(stack, "none", ExperienceMemory(), eager=False)
        failed = stack.episode(TASK, INIT, 7, controller=controller, max_steps=20)
        assert failed.run().outcome == "failure" and failed.memory_delta().num_steps(key) == 0
        assert env.drawn == []  # the stand-in reads no image, and no one needed v
        ok = stack.episode(TASK, INIT, 7, controller=controller)
        assert ok.run().outcome == "success"
        assert env.drawn == [("agentview", env.image_size, env.state_id)]  # the success image only
        delta = ok.memory_delta()
    stored = delta.num_steps(key)
    assert stored == ok._trail.first_goal + 1
    # each stored step's v drew agentview of the state that step acted on, once, after the episode
    states = sorted(s for c, _, s in env.drawn[1:])
    assert len(env.drawn) == 1 + stored and len(set(states)) == stored
    assert [env.steps_of[s] for s in states] == list(range(stored))


def test_a_success_kept_for_its_image_only_draws_no_v_and_pairs_only_keeps_no_image():
    env = ProbeEnv("spatial", cameras=CAMERAS)
    with _stack("scripted", env=env) as stack:
        key = stack.task(TASK).key
        ok = stack.episode(TASK, INIT, 7, controller=_controller(stack, "none", ExperienceMemory(), False))
        assert ok.run().outcome == "success"
        drawn = len(env.drawn)  # the success image
        images = ok.memory_delta(MemoryParts(pairs=False, images=True))
        assert len(env.drawn) == drawn  # module C's image was at hand; no step's v was drawn
        pairs = ok.memory_delta(MemoryParts(pairs=True, images=False))
        full = ok.memory_delta(ALL_PARTS)
    assert (images.num_steps(key), images.num_images(key)) == (0, 1)
    assert np.array_equal(images.success_images(key), full.success_images(key))
    assert pairs.num_images(key) == 0 and pairs.num_steps(key) == full.num_steps(key) > 0
    assert np.array_equal(pairs.features(key), full.features(key))
    assert np.array_equal(pairs.actions(key), full.actions(key))


def test_a_forked_episode_gives_the_memory_of_the_unforked_one():
    with _stack("scripted") as stack:
        key = stack.task(TASK).key
        controller = _controller(stack, "none", ExperienceMemory(), eager=False)
        seed = episode_seed("spatial", TASK, INIT, 0)
        whole = stack.episode(TASK, INIT, seed, controller=controller)
        assert whole.run().outcome == "success"
        reference = whole.memory_delta()
        parent = stack.episode(TASK, INIT, seed, controller=controller)
        parent.start()
        for _ in range(20):
            parent.step()
        snap = parent.snapshot()
        for _ in range(15):  # the parent goes on past the snapshot; its own steps' v stay unread
            parent.step()
        child = parent.fork(snap)
        while not child.done:
            child.step()
        assert child.result.outcome == "success"
        _same_memory(child.memory_delta(), reference, key)
        parent.restore(snap)  # and the parent rewound to the snapshot finishes as the whole did
        while not parent.done:
            parent.step()
        _same_memory(parent.memory_delta(), reference, key)
    assert reference.num_steps(key) > 20


def test_a_lazy_feature_is_computed_once_on_demand_and_pickles_as_its_value():
    env = TabletopEnv("spatial", image_size=32, cameras=("agentview",))
    try:
        calls = []

        def extract(obs):
            calls.append(obs)
            return ImageFeatures(size=4)(obs)

        obs = env.reset(0, 0)
        v = LazyFeature(extract, obs)
        env.step(np.zeros(7))  # the state moves on before anyone reads v
        assert not v.computed and obs.images.drawn() == ()
        want = ImageFeatures(size=4)(env.reset(0, 0))
        copied = copy.deepcopy(v)
        assert copied is v and calls == []  # copies share the one handle
        assert np.array_equal(v.value, want) and v.value is v.value and len(calls) == 1
        back = pickle.loads(pickle.dumps(LazyFeature(extract, obs)))
        assert back.computed and np.array_equal(back.value, want)
        with pytest.raises(ValueError, match="'wrist' not in the observation"):
            feature_of(ImageFeatures(camera="wrist"), obs)  # at its step, without drawing
    finally:
        env.close()


def test_a_policy_that_does_not_say_what_it_caches_gets_v_at_its_step():
    class Own:
        def __init__(self) -> None:
            self.calls = 0

        def features(self, obs):
            self.calls += 1
            return np.arange(3.0)

    own = Own()
    v = feature_of(PolicyFeatures(own, ImageFeatures()), object())
    assert v.computed and own.calls == 1 and np.array_equal(v.value, np.arange(3, dtype=np.float32))


def test_a_policys_v_left_by_its_model_call_is_taken_at_its_step():
    """A policy's own v from inside its model call (`cached_features`) is kept, even where a later
    `features(obs)` would give other bits; a v it would have to compute waits until read."""

    class Chunked:
        def __init__(self) -> None:
            self.cache, self.recomputed = None, 0

        def act(self, obs) -> None:
            self.cache = (obs, np.full(3, 1 + 2e-7))  # the forward's rounding

        def features(self, obs):
            if self.cache is not None and self.cache[0] is obs:
                return self.cache[1]
            self.recomputed += 1
            return np.ones(3)

        def cached_features(self, obs):
            return self.cache[1] if self.cache is not None and self.cache[0] is obs else None

    policy, queried, between = Chunked(), object(), object()
    features = PolicyFeatures(policy, ImageFeatures())
    policy.act(queried)
    v_query, v_between = feature_of(features, queried), feature_of(features, between)
    policy.act(object())  # the next query: the cache holds another observation now
    assert v_query.computed and not v_between.computed and policy.recomputed == 0
    assert np.array_equal(v_query.value, np.full(3, 1 + 2e-7, np.float32))
    assert np.array_equal(v_between.value, np.ones(3, np.float32)) and policy.recomputed == 1


@pytest.mark.libero
def test_libero_frames_read_after_the_env_moved_on_are_the_live_ones():
    """Late v on LIBERO: a frame read after later steps is the frame a read at its step gave."""
    pytest.importorskip("libero.libero", reason="needs the [libero] extra")
    from sct_core.envs.factory import make_env

    env = make_env("libero", "spatial", cameras=("agentview", "wrist"))
    try:
        actions = np.random.default_rng(5).uniform(-1, 1, (6, 7))
        late = [env.reset(0, 2)] + [env.step(a) for a in actions]  # nothing read yet
        live = [env.reset(0, 2)]
        frames = [{c: live[0].images[c] for c in ("agentview", "wrist")}]
        for a in actions:
            live.append(env.step(a))
            frames.append({c: live[-1].images[c] for c in ("agentview", "wrist")})
        for t, (obs, want) in enumerate(zip(late, frames, strict=True)):
            for camera, image in want.items():
                assert np.array_equal(obs.images[camera], image), (t, camera)
    finally:
        env.close()
