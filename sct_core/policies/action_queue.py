"""The rest of a server's action chunk, executed open-loop: shared by the chunked remote clients
(`openpi`, `oft`) and part of a fork's snapshot.

Each chunk is aligned to the step of the observation it was asked for: its action i is for that
step + i. Each chunk executes `horizon` actions (`--replan-steps`; None: the rest of the chunk).

- `prefetch` = 0 (the default, as openpi's and OFT's LIBERO evals): when the queue is empty the
  server is asked from this step's observation and the episode waits for the answer.
- `prefetch` = P >= 1 (`--prefetch-steps`, issue 22 item 4): once P or fewer actions are left after
  a step's action is taken, the request for that step's observation is encoded on the calling
  thread (it reads the frames, which the env's GL context draws) and sent from a worker thread, so
  the server answers while the physics runs the last queued actions. Its chunk starts with the
  actions for the steps executed from the old chunk meanwhile (at most P + 1); those are dropped
  and the next `horizon` are executed, so requests go out as often as without prefetching, P steps
  earlier. The policy therefore acts on an observation up to P + 1 steps older than it would: a
  change of the method (LeRobot's asynchronous inference trades the same staleness for the same
  overlap), so it is off unless asked for. The outcome does not depend on how fast the server
  answers. With the whole chunk executed (OFT's default) the dropped actions are lost: each
  chunk then executes K - (P + 1) of its K.

A snapshot holds the queue as it was at its step (copies), with a prefetched chunk still in flight
awaited first: restoring it puts back exactly those actions, so a restored or forked episode
executes what the server chose for the steps before the fork (their common past), never a chunk
the policy fetched afterwards for another branch. When the restored queue runs out, the next
`act()` asks the server again from the episode's own observation. `requery_on_restore` drops the
restored actions (and a prefetched chunk) instead: the server is asked at the fork step.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

import numpy as np

Encode = Callable[[], Any]  # this step's request body (called on the episode's thread)
Send = Callable[[Any], Sequence[np.ndarray]]  # the server's whole chunk for a body


def check_prefetch(prefetch: int, horizon: int | None, chunk: int | None = None) -> None:
    """The next request goes out while the current chunk runs (P < horizon), and every chunk keeps
    an action after the ones already run (P + 1 < its length, where that is known)."""
    if isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 0:
        raise ValueError(f"--prefetch-steps must be an integer >= 0, got {prefetch!r}")
    if prefetch and horizon is not None and prefetch >= horizon:
        raise ValueError(
            f"--prefetch-steps {prefetch} asks before a chunk of {horizon} executed actions has begun: "
            f"use --prefetch-steps <= {horizon - 1}"
        )
    if prefetch and chunk is not None and prefetch + 1 >= chunk:
        raise ValueError(
            f"--prefetch-steps {prefetch} leaves nothing of the server's {chunk}-action chunks (the first "
            f"{prefetch + 1} are for steps already run): use --prefetch-steps <= {chunk - 2}"
        )


class _Done:
    """A prefetched answer (or its error) that has arrived: what a snapshot keeps."""

    __slots__ = ("chunk", "error")

    def __init__(self, future: Future) -> None:
        try:
            self.chunk, self.error = future.result(), None
        except Exception as exc:  # noqa: BLE001 - raised where the chunk is needed, as a wait would
            self.chunk, self.error = None, exc

    def result(self):
        if self.error is not None:
            raise self.error
        return self.chunk


class ActionQueue:
    def __init__(self, requery_on_restore: bool = False, horizon: int | None = None, prefetch: int = 0):
        check_prefetch(prefetch, horizon)
        self.requery_on_restore = requery_on_restore
        self.horizon, self.prefetch = horizon, prefetch
        self._actions: list[np.ndarray] = []
        self._pending: tuple[Future | _Done, int] | None = None  # (answer, actions to drop)
        self._pool: ThreadPoolExecutor | None = None

    def __len__(self) -> int:
        return len(self._actions)

    def clear(self) -> None:
        """Forget the queue; a request in flight is awaited first (its answer would otherwise be
        read as the next request's on a connection that carries one request at a time)."""
        self._settle()
        self._actions, self._pending = [], None

    def close(self) -> None:
        self.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def next(self, encode: Encode, send: Send) -> np.ndarray:
        """This step's action: the next queued one; when none is left, the prefetched chunk or
        `send(encode())`'s. May start the next request (see the module docstring)."""
        if not self._actions:
            if self._pending is not None:
                answer, drop = self._pending
                self._pending = None
                self._actions = self._window(answer.result(), drop)
            else:
                self._actions = self._window(send(encode()), 0)
        action = self._actions.pop(0)
        if self.prefetch and self._pending is None and len(self._actions) <= self.prefetch:
            body = encode()
            if self._pool is None:
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="policy-prefetch")
            self._pending = (self._pool.submit(send, body), len(self._actions) + 1)
        return action

    def _window(self, chunk: Sequence[np.ndarray], drop: int) -> list[np.ndarray]:
        """The actions of `chunk` to execute: `horizon` of them (or the rest) after the `drop`
        already-run steps."""
        actions = [np.array(a, dtype=np.float64) for a in chunk]
        if not actions:
            raise ValueError("the policy server answered an empty action chunk")
        if drop >= len(actions):
            check_prefetch(self.prefetch, None, len(actions))  # says what to use instead
            raise ValueError(f"a {len(actions)}-action chunk asked {drop} steps ahead has no action left")
        end = len(actions) if self.horizon is None else drop + self.horizon
        return actions[drop:end]

    def _settle(self) -> None:
        """Wait for a request in flight; keep its answer (or error) as arrived."""
        if self._pending is not None and isinstance(self._pending[0], Future):
            self._pending = (_Done(self._pending[0]), self._pending[1])

    def get_state(self) -> tuple:
        self._settle()
        return tuple(a.copy() for a in self._actions), self._pending

    def set_state(self, state: tuple) -> None:
        self._settle()  # this branch's own request in flight: answered before it is dropped
        actions, pending = state
        if self.requery_on_restore:
            self._actions, self._pending = [], None
        else:
            self._actions, self._pending = [np.array(a, dtype=np.float64) for a in actions], pending
