"""Where a round's episodes run: in this process, in a pool of spawned processes, or as Ray tasks.
Each backend yields (index, (result, memory delta)) as episodes finish; an episode whose worker
died ends as "error" (run again on resume) instead of ending the run."""

from __future__ import annotations

import multiprocessing
import os
import signal
import socket
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from sct_core.evaluation.interruption import check_signals, signals_deferred
from sct_core.evaluation.jobs import EpisodeJob, run_job, setup_error
from sct_core.evaluation.parent_watch import die_with_parent, watch_pid
from sct_core.memory import ExperienceMemory
from sct_core.preflight import SetupError
from sct_core.records import EpisodeResult

BACKENDS = ("local", "ray")

Output = tuple[EpisodeResult, ExperienceMemory]


class InlineBackend:
    """Runs episodes one after another in this process (workers = 1)."""

    def run(self, items: Sequence[tuple[EpisodeJob, ExperienceMemory]]) -> Iterator[tuple[int, Output]]:
        for i, (job, mem) in enumerate(items):
            yield i, run_job(job, mem)

    def close(self, kill: bool = False) -> None:
        pass


def share_cores(workers: int) -> None:
    """Environment for worker processes, read at their start: one-threaded BLAS (the mat-vecs are
    small), and Mesa llvmpipe's rasteriser threads and torch's intra-op threads split between the
    workers so that W renderers and W policies do not each spread over every core (a torch policy
    with default threads: 33 s against 20 s for 8 tiny-VLA episodes on 2 workers, 2 cores)."""
    share = str(max(1, (os.cpu_count() or 1) // workers))
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    os.environ.setdefault("LP_NUM_THREADS", share)
    os.environ.setdefault("OMP_NUM_THREADS", share)


def start_worker(parent_pid: int) -> None:
    """Workers leave Ctrl+C to the main process (which stops them), instead of each printing a
    KeyboardInterrupt traceback, and end when it is killed (`parent_watch`)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)


class PoolBackend:
    """A pool of `workers` spawned processes (spawn: no MuJoCo/EGL state is forked)."""

    def __init__(self, workers: int) -> None:
        share_cores(workers)
        self._workers = workers
        self._pool = self._start()

    def _start(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            max_workers=self._workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=start_worker,
            initargs=(os.getpid(),),
        )

    def run(self, items: Sequence[tuple[EpisodeJob, ExperienceMemory]]) -> Iterator[tuple[int, Output]]:
        """As they finish. A worker that dies (killed, out of memory, a crash in C code) breaks the
        pool: its episodes and the others not done end as "error" (run again on resume), and the
        next round gets a new pool."""
        futures = {self._pool.submit(run_job, job, mem): i for i, (job, mem) in enumerate(items)}
        pending, broken = set(futures), False
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                i = futures[fut]
                try:
                    out = fut.result()
                except BrokenProcessPool:
                    broken = True
                    message = "worker: its process died while it ran (killed, out of memory or a crash)"
                    out = setup_error(items[i][0], message), ExperienceMemory()
                yield i, out
        if broken:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._start()

    def close(self, kill: bool = False) -> None:
        """Wait for the workers to exit; `kill`: terminate them at once (an interrupted run: the
        episodes in flight are lost and run again on resume)."""
        procs = list((self._pool._processes or {}).values())  # no public way to stop busy workers
        self._pool.shutdown(wait=not kill, cancel_futures=True)
        if kill:
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(timeout=30)


class RayBackend:
    """The same rounds as Ray tasks: `ray.init()` locally (num_cpus = workers) or `address`."""

    def __init__(self, workers: int, address: str | None = None) -> None:
        import ray

        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            share_cores(workers)
            # Ray's C++ failure handler claims SIGTERM and, on shutdown, resets it to the default
            # action, under our handlers: a second Ctrl+C while the workers stop would then kill
            # the run before it can say what it saved.
            os.environ.setdefault("RAY_DISABLE_FAILURE_SIGNAL_HANDLER", "1")
            env = {"env_vars": {k: v for k, v in os.environ.items() if k in _FORWARD_ENV}}
            if address:
                _join(ray, address, env)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, runtime_env=env, log_to_driver=False)
        # A task whose worker process or node dies (killed, out of memory, a host lost) runs again
        # on a live node, up to this many times, before it ends as an "error" episode that a
        # re-run redoes; Ray's default, set here so that it does not change under us. Exceptions
        # raised by an episode are not retried (run_job turns them into error results itself).
        self._task = ray.remote(num_cpus=1, max_retries=_RAY_RETRIES, retry_exceptions=False)(_ray_job)
        self._driver = None if address else os.getpid()  # a cluster's workers run on other hosts

    def run(self, items: Sequence[tuple[EpisodeJob, ExperienceMemory]]) -> Iterator[tuple[int, Output]]:
        cwd = os.getcwd()
        refs = {self._task.remote(job, mem, self._driver, cwd): i for i, (job, mem) in enumerate(items)}
        self._pending = list(refs)
        while self._pending:
            with signals_deferred():  # a signal raised inside Ray's client becomes a SystemError
                done, self._pending = self._ray.wait(self._pending, num_returns=1, timeout=0.5)
                answers = [(refs[ref], self._answer(ref, items[refs[ref]][0])) for ref in done]
            check_signals()
            yield from answers

    def _answer(self, ref, job: EpisodeJob) -> Output:
        try:
            return self._ray.get(ref)
        except self._ray.exceptions.RayError as exc:  # a worker or node that died, after Ray's retries
            message = f"worker: {type(exc).__name__}: {str(exc).strip().splitlines()[0]}"
            return setup_error(job, message), ExperienceMemory()

    def close(self, kill: bool = False) -> None:
        """Shut Ray down (if this backend started it); `kill`: cancel the tasks in flight first."""
        if kill:
            for ref in getattr(self, "_pending", []):
                self._ray.cancel(ref, force=True)
        if self._owns:
            self._ray.shutdown()


_RAY_RETRIES = 3


def _join(ray, address: str, runtime_env: dict) -> None:
    """`ray.init(address)`, or one line (`SetupError`) before the first episode: against an address
    where nothing listens, `ray.init` retries for minutes, printing C++ warnings."""
    if address != "auto":  # auto: the cluster `ray start` last started on this host
        host, sep, port = address.removeprefix("ray://").rpartition(":")
        if not (sep and host and port.isdigit()):
            raise SetupError(
                f"--ray-address must be HOST:PORT (as `ray start --head` printed it), "
                f"ray://HOST:PORT or auto; got {address!r}"
            )
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=5).close()
        except OSError as exc:
            raise SetupError(
                f"--ray-address {address}: no Ray cluster answers there ({exc.strerror or exc}); start "
                f"one with `ray start --head --port={port}` on {host}, or pass the address it printed"
            ) from None
    try:
        ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as exc:  # e.g. none found, another Ray version
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise SetupError(f"--ray-address {address}: cannot join the Ray cluster: {first}") from None


def _ray_job(job: EpisodeJob, memory: ExperienceMemory, driver_pid: int | None, cwd: str) -> Output:
    """`run_job` in a Ray worker, which exits once the local eval that started Ray is gone (its
    parent is the raylet, so only polling the driver's pid tells). It works in the driver's folder
    where that exists (on a cluster: a file system shared at the same path), so that relative
    paths (--out's traces, --record-dir, checkpoints) mean what they mean to the driver, not
    whatever folder `ray start` ran in."""
    if driver_pid is not None:
        watch_pid(driver_pid)
    if os.path.isdir(cwd):
        os.chdir(cwd)
    return run_job(job, memory)


_FORWARD_ENV = (
    "MUJOCO_GL",
    "PYOPENGL_PLATFORM",
    "HF_HUB_OFFLINE",
    "TRANSFORMERS_OFFLINE",
    "OPENBLAS_NUM_THREADS",
    "LP_NUM_THREADS",
    "OMP_NUM_THREADS",
)


def make_backend(backend: str, workers: int, ray_address: str | None = None):
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {', '.join(BACKENDS)}; got {backend!r}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if ray_address and backend != "ray":
        raise ValueError("--ray-address needs --backend ray")
    if backend == "ray":
        return RayBackend(workers, ray_address)
    return InlineBackend() if workers == 1 else PoolBackend(workers)
