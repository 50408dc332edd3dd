"""The app's warm-up off the page's path (issue 26 point 13): the same `sct_core.warmup.run_warmup`
the foreground warm-up runs, in a spawned process with a stack of its own (no display, no
recording), so it uses the second core while the page stays usable and its episodes run at
evaluation speed. The session swaps the memory it returns in between two steps
(`Session.warm_up_in_background`).

Spawned (not forked): no MuJoCo / EGL / torch state crosses; the child builds its own stack from
the session's `RunSpec`. It ends with the app (Linux parent-death signal and a pid watch,
`sct_core.evaluation.parent_watch`), or when `cancel()`ed. Its messages, read by a thread here:
("progress", done, total), then ("done", memory, successes, total) or ("error", text).

This module imports only the standard library at its top: the child unpickles its target from it
and sets its thread counts before MuJoCo and torch load.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True)
class WarmUpJob:
    """What the child needs (plain values: they cross the process border)."""

    spec: object  # sct_core.stack.RunSpec of the session's suite
    config: object  # sct_core.config.SCTConfig: the session controller's settings (modules go off)
    task_id: int
    episodes: int
    exclude: tuple[int, ...]
    base_seed: int


def _child(job: WarmUpJob, conn, parent_pid: int) -> None:
    # one core for the child: the app's loop keeps the other (set before MuJoCo / torch load)
    for key in ("LP_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[key] = "1"
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C is the app's to handle
    from sct_core.evaluation.parent_watch import die_with_parent

    die_with_parent(parent_pid)
    try:
        from sct_core.process_env import configure_process

        configure_process()
        import torch

        torch.set_num_threads(1)
        from sct_core.memory import ExperienceMemory
        from sct_core.stack import build_stack
        from sct_core.warmup import run_warmup

        spec = job.spec.replace(record="none", memory=None)
        with build_stack(spec, memory=ExperienceMemory()) as stack:
            stack.controller.update_config(job.config)
            task = stack.task(job.task_id)
            added, successes, total = run_warmup(
                stack,
                task,
                job.episodes,
                exclude=job.exclude,
                base_seed=job.base_seed,
                on_episode=lambda done, n: conn.send(("progress", done, n)),
            )
        conn.send(("done", added, successes, total))
    except Exception as exc:  # noqa: BLE001 - shown on the page; the app keeps its empty memory
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


class BackgroundWarmUp:
    """One warm-up running in a child process. `on_message(kind, *values)` is called from a
    thread of this process for each message (the session hands it to its worker)."""

    def __init__(self, job: WarmUpJob, on_message: Callable[..., None]) -> None:
        self.job = job
        ctx = multiprocessing.get_context("spawn")
        receive, send = ctx.Pipe(duplex=False)
        self._process = ctx.Process(
            target=_child, args=(job, send, os.getpid()), name="vla-sct-warm-up", daemon=True
        )
        self._process.start()
        send.close()  # the child holds the only sending end: its exit ends `recv` here
        self._cancelled = threading.Event()
        self._thread = threading.Thread(
            target=self._read, args=(receive, on_message), name="vla-sct-warm-up-reader", daemon=True
        )
        self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread.is_alive() and not self._cancelled.is_set()

    def _read(self, conn, on_message: Callable[..., None]) -> None:
        ended = False
        try:
            while not self._cancelled.is_set():
                try:
                    message = conn.recv()
                except (EOFError, OSError):
                    break
                on_message(*message)
                ended = message[0] in ("done", "error")
                if ended:
                    break
        finally:
            conn.close()
            self._process.join(timeout=5)
            if not ended and not self._cancelled.is_set():
                code = self._process.exitcode
                on_message("error", f"the warm-up process ended without a result (exit code {code})")

    def cancel(self) -> None:
        """Stop the child (a new suite or task, the app closing); its result is never delivered."""
        self._cancelled.set()
        if self._process.is_alive():
            self._process.terminate()
        self._process.join(timeout=5)
