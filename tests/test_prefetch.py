"""`--prefetch-steps` (issue 22 item 4): the next request goes out before a chunk's executed part
ends and is answered while the physics runs the rest. What must hold: every executed action is the
one its chunk meant for that very step (chunks are aligned to the step of their observation), none
is more than P + 1 steps older than without prefetching, requests go out as often as without where
the chunks are long enough, the result does not depend on how fast the server answers, the request
is encoded on the episode's thread and sent from another, snapshots and resets wait for a request
in flight, and an error in the background ends the step that needed the chunk."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sct_core.policies.action_queue import ActionQueue, check_prefetch
from sct_core.policies.oft import OftPolicyConfig
from sct_core.policies.spec import PolicySpec


class Server:
    """Answers a body `t` (the step of the observation) with K actions: action i is
    [t + i (the step it is meant for), t (its observation's step), request index, 0...]."""

    def __init__(self, k: int, delay=lambda n: 0.0, fail_at: int | None = None):
        self.k, self.delay, self.fail_at = k, delay, fail_at
        self.bodies: list[int] = []
        self.threads: list[str] = []

    def send(self, body: int) -> np.ndarray:
        n = len(self.bodies)
        self.bodies.append(body)
        self.threads.append(threading.current_thread().name)
        time.sleep(self.delay(n))
        if n == self.fail_at:
            raise RuntimeError(f"server failed on request {n}")
        chunk = np.zeros((self.k, 7))
        chunk[:, 0] = body + np.arange(self.k)
        chunk[:, 1] = body
        chunk[:, 2] = n
        return chunk


def run(queue: ActionQueue, server: Server, steps: int, start: int = 0) -> list[np.ndarray]:
    encoded_on: list[str] = []

    def encoder(t):
        def encode():
            encoded_on.append(threading.current_thread().name)
            return t

        return encode

    out = [queue.next(encoder(t), server.send) for t in range(start, start + steps)]
    assert set(encoded_on) <= {threading.current_thread().name}  # frames are read on this thread
    return out


@settings(max_examples=40, deadline=None)
@given(
    k=st.integers(2, 12), horizon=st.integers(2, 12), prefetch=st.integers(0, 10), steps=st.integers(1, 40)
)
def test_every_action_is_the_one_its_chunk_meant_for_that_step(k, horizon, prefetch, steps):
    if prefetch >= horizon or prefetch + 1 >= k:
        prefetch = 0  # asked before its chunk began, or nothing of a chunk left (validated: below)
    server = Server(k)
    queue = ActionQueue(horizon=horizon, prefetch=prefetch)
    actions = run(queue, server, steps)
    queue.close()
    for t, a in enumerate(actions):
        assert a[0] == t  # the step its chunk meant it for is the step it ran at
        age = t - a[1]
        assert 0 <= age < k
        if a[2] == 0 or not prefetch:
            assert age < horizon  # a chunk asked when it was needed: its first `horizon` actions
        else:
            assert 1 <= age < prefetch + 1 + horizon  # at most P + 1 steps older than that
    if prefetch == 0:  # the evals' protocol: ask when empty, from this step, and wait
        assert server.bodies == list(range(0, steps, min(horizon, k)))
        assert set(server.threads) == {threading.current_thread().name}
    else:
        if len(server.bodies) > 1:
            assert threading.current_thread().name not in server.threads[1:]  # sent in the background
        if prefetch + 1 + horizon <= k:  # the chunks are long enough: asked as often as without
            assert set(np.diff(server.bodies[1:])) <= {horizon}


def test_prefetch_asks_before_the_chunk_ends_and_drops_the_steps_already_run():
    server = Server(k=8)
    queue = ActionQueue(horizon=8, prefetch=2)
    actions = run(queue, server, 20)
    queue.close()
    # chunk 0 from step 0 runs steps 0-7; with 2 left after step 5 it asks from step 5; that chunk's
    # actions 3-7 run steps 8-12 (it asks from step 10, 2 left); and so on.
    assert server.bodies == [0, 5, 10, 15]
    assert [int(a[2]) for a in actions] == [0] * 8 + [1] * 5 + [2] * 5 + [3] * 2


def test_the_outcome_does_not_depend_on_how_fast_the_server_answers():
    fast = run(ActionQueue(horizon=6, prefetch=2), Server(6), 30)
    rng = np.random.default_rng(0)
    delays = rng.uniform(0, 0.02, 50)
    slow = run(ActionQueue(horizon=6, prefetch=2), Server(6, delay=lambda n: delays[n]), 30)
    np.testing.assert_array_equal(np.stack(fast), np.stack(slow))


def test_a_snapshot_waits_for_the_request_in_flight_and_a_restore_continues_the_same():
    server = Server(8, delay=lambda n: 0.05)
    queue = ActionQueue(horizon=8, prefetch=3)
    run(queue, server, 6)  # the request from step 4 is in flight
    state = queue.get_state()
    assert len(server.bodies) == 2
    rest = run(queue, server, 10, start=6)

    other = ActionQueue(horizon=8, prefetch=3)
    other.set_state(state)
    again = run(other, Server(8), 10, start=6)
    np.testing.assert_array_equal(
        np.stack(rest)[:, :2], np.stack(again)[:, :2]
    )  # same steps, same observations
    queue.close()
    other.close()


def test_requery_on_restore_drops_a_prefetched_chunk_too():
    server = Server(8)
    queue = ActionQueue(requery_on_restore=True, horizon=8, prefetch=3)
    run(queue, server, 6)
    other = ActionQueue(requery_on_restore=True, horizon=8, prefetch=3)
    other.set_state(queue.get_state())
    fresh = Server(8)
    first = run(other, fresh, 1, start=6)[0]
    assert fresh.bodies == [6] and first[1] == 6  # asked at the restore step itself
    queue.close()
    other.close()


def test_an_error_in_the_background_ends_the_step_that_needed_the_chunk():
    server = Server(8, fail_at=1)
    queue = ActionQueue(horizon=8, prefetch=2)
    run(queue, server, 8)  # the failing request (from step 5) went out; chunk 0 still runs to step 7
    with pytest.raises(RuntimeError, match="request 1"):
        run(queue, server, 1, start=8)
    queue.close()


def test_clear_waits_for_the_request_in_flight_before_the_next_episode_asks():
    server = Server(8, delay=lambda n: 0.05 if n == 1 else 0.0)
    queue = ActionQueue(horizon=8, prefetch=2)
    run(queue, server, 6)
    queue.clear()  # a new episode: its first action comes from its own first observation
    first = run(queue, server, 1, start=100)[0]
    assert first[1] == 100 and len(server.bodies) == 3
    queue.close()


def test_prefetch_that_leaves_nothing_to_execute_is_refused():
    check_prefetch(4, 5)
    check_prefetch(4, None)  # the chunk's length is known at its first answer
    with pytest.raises(ValueError, match="--prefetch-steps <= 4"):
        check_prefetch(5, 5)  # asked before its chunk began
    with pytest.raises(ValueError, match="--prefetch-steps <= 6"):
        check_prefetch(7, None, chunk=8)
    with pytest.raises(ValueError, match="--prefetch-steps must be an integer >= 0"):
        check_prefetch(-1, 5)
    queue = ActionQueue(horizon=None, prefetch=4)
    with pytest.raises(ValueError, match="--prefetch-steps <= 2"):
        run(queue, Server(4), 6)  # a 4-action chunk asked 4 steps ahead has nothing left
    queue.close()


def test_the_flag_is_checked_before_any_episode():
    with pytest.raises(ValueError, match="--prefetch-steps is for --policy"):
        PolicySpec(name="tinyvla", prefetch_steps=2)
    with pytest.raises(ValueError, match="--prefetch-steps <= 4"):
        PolicySpec(name="openpi", url="ws://127.0.0.1:1", replan_steps=5, prefetch_steps=5)
    with pytest.raises(ValueError, match="--prefetch-steps <= 4"):  # openpi's default: 5 executed
        PolicySpec(name="openpi", url="ws://127.0.0.1:1", prefetch_steps=9)
    with pytest.raises(ValueError, match="--prefetch-steps <= 3"):
        OftPolicyConfig(url="http://127.0.0.1:1", replan_steps=4, prefetch_steps=4)
    assert (
        PolicySpec(name="remote-oft", url="http://127.0.0.1:1", prefetch_steps=2).kwargs("spatial")[
            "prefetch_steps"
        ]
        == 2
    )
