"""The app's session: owns the env, policy, controller, memory and the current `Episode`, and one
worker thread that runs everything that touches physics or drawing (play loop, steps, resets,
warm-up) in order. GUI callbacks only enqueue work or change the config under the lock, so a
slider never races a step: a change lands between two steps and applies from the next one.

One thread also because the env's offscreen OpenGL (EGL) context is bound to the thread that made
it: methods marked `@on_worker` run on the worker even when called from elsewhere (tests, main).
"""

from __future__ import annotations

import dataclasses
import functools
import queue
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from app.layout import Page
from app.view import AppView
from app.wiring import build_controller, build_env, build_policy, default_memory_path, load_memory
from sct_core.config import SCTConfig, replace_path, with_modules
from sct_core.controller import task_key
from sct_core.memory import ExperienceMemory
from sct_core.records import EpisodeResult, StepRecord
from sct_core.runner import PROTOCOLS, Episode, episode_seed, find_task, run_episode_delta


@dataclass(frozen=True)
class EpisodeChoice:
    """Which episode to run: the same choice and config always give the same trajectory."""

    suite: str
    task_id: int = 0
    init_state: int = 0
    seed: int = 0
    protocol: str = "first-success"

    def __post_init__(self) -> None:
        for name in ("task_id", "init_state", "seed"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
        if self.protocol not in PROTOCOLS:
            raise ValueError(f"protocol must be one of {', '.join(PROTOCOLS)}; got {self.protocol!r}")


@dataclass(frozen=True)
class SessionOptions:
    env_name: str = "embedded"
    policy: str = "scripted"
    policy_kwargs: dict = dataclasses.field(default_factory=dict)  # url, checkpoint_dir, unnorm_key
    memory_path: Path | None = None  # None: one default file per suite (see wiring)
    warmup_episodes: int = 4
    learn_online: bool = False  # off: a re-run sees the same memory, so only the settings differ

    def __post_init__(self) -> None:
        if isinstance(self.warmup_episodes, bool) or self.warmup_episodes < 0:
            raise ValueError(f"warmup_episodes must be >= 0, got {self.warmup_episodes!r}")


def on_worker(method):
    """Run the method on the session's worker thread and wait for its result (or exception)."""

    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        if threading.current_thread() is self._worker:
            return method(self, *args, **kwargs)
        return self._call(lambda: method(self, *args, **kwargs))

    return wrapper


def memory_summary(memory: ExperienceMemory, key: str, path: Path) -> str:
    steps, images = memory.num_steps(key), memory.num_images(key)
    note = "" if images else " — empty: press **Warm up**"
    return (
        f"**Memory** for `{key}`: {steps} success steps, {images} success images{note}  \n"
        f"{len(memory.tasks())} task(s) in `{path}`"
    )


class Session:
    def __init__(
        self,
        options: SessionOptions,
        choice: EpisodeChoice,
        config: SCTConfig,
        recorder=None,
        record_mode: str = "none",
    ):
        self.options = options
        self.page: Page | None = None  # see attach(): the page is built with this session as its Controls
        self.view: AppView | None = None
        self.choice, self.config = choice, config
        self.recorder, self.record_mode = recorder, record_mode
        self.env = self.policy = self.controller = None
        self.episode: Episode | None = None
        self.memory = ExperienceMemory()
        self.memory_path = Path()
        self.playing = False
        self.speed = 20.0  # steps per second; 0 = as fast as possible
        self.steps_run = 0
        self._lock = threading.RLock()
        self._jobs: queue.Queue[Callable[[], None]] = queue.Queue()
        self._closed = threading.Event()
        self._worker = threading.Thread(target=self._loop, name="vla-sct-session", daemon=True)
        self._worker.start()

    def attach(self, page: Page, view: AppView) -> None:
        self.page, self.view = page, view

    # -- synchronous operations (worker thread or tests) ----------------------------------------

    @on_worker
    def open(self) -> None:
        """Build env, policy, controller and memory for `choice.suite`; start a paused episode."""
        with self._lock:
            if self.env is not None:
                self.env.close()
            self.env = build_env(self.options.env_name, self.choice.suite)
            self.policy = build_policy(
                self.options.policy, self.env, self.options.env_name, **self.options.policy_kwargs
            )
            self.memory_path = self.options.memory_path or default_memory_path(
                self.options.env_name, self.choice.suite
            )
            self.memory, note = load_memory(self.memory_path)
            self.controller = build_controller(self.config, self.memory, self.env, self.policy)
            self._show_memory(note)
            self.start_episode()

    @on_worker
    def start_episode(self) -> None:
        """A fresh episode for the current choice and config, paused before its first step."""
        with self._lock:
            self.controller.update_config(self.config)
            observers = (self.view,) + ((self.recorder,) if self.recorder is not None else ())
            c = self.choice
            self.episode = Episode(
                self.env,
                self.policy,
                self.controller,
                c.task_id,
                c.init_state,
                c.seed,
                c.protocol,
                observers=observers,
                env_name=self.options.env_name,
            )
            task = self.episode.task
            self.page.episode.show_choice(
                self.env.tasks(), c.task_id, c.init_state, task.num_init_states, c.seed, c.protocol, c.suite
            )
            self.episode.start()
            self.page.recording.show(self._recording_path(), self.record_mode)
            if self.episode.done:
                self._finish()

    @on_worker
    def step(self) -> StepRecord | None:
        """One control step of the current episode (None when it is finished)."""
        with self._lock:
            if self.episode is None or self.episode.done:
                return None
            record = self.episode.step()
            self.steps_run += 1
            if self.episode.done:
                self._finish()
            elif not self.playing:
                self.view.flush(plots=True)  # a single step is always shown at once
            return record

    @on_worker
    def run_to_end(self) -> EpisodeResult:
        while self.step() is not None:
            pass
        return self.episode.result

    @on_worker
    def rerun(self) -> None:
        """Same initial state and seed with the current settings; the old path stays for comparison."""
        with self._lock:
            self.view.show_previous_run()
            self.start_episode()

    @on_worker
    def choose(self, **changes) -> None:
        """Switch suite / task / initial state / seed / protocol and start that episode paused."""
        with self._lock:
            new = dataclasses.replace(self.choice, **changes)
            if "task_id" in changes or "suite" in changes:
                new = dataclasses.replace(new, init_state=0) if "init_state" not in changes else new
            suite_changed = new.suite != self.choice.suite
            self.choice = new
            self.playing = False
            if suite_changed:
                self.open()
            else:
                self.start_episode()

    def set_param(self, path: str, value: object) -> SCTConfig:
        """Change one SCT knob (dotted config path); the controller uses it from the next step."""
        with self._lock:
            self.config = replace_path(self.config, path, value)
            if self.controller is not None:
                self.controller.update_config(self.config)
            return self.config

    @on_worker
    def warm_up(self, episodes: int | None = None) -> int:
        """Fill the memory for the current task from bare-policy episodes on initial states
        disjoint from the chosen one (counting down from the last); returns the successes."""
        n = self.options.warmup_episodes if episodes is None else episodes
        with self._lock:
            task = find_task(self.env, self.choice.task_id)
            states = [s for s in range(task.num_init_states - 1, -1, -1) if s != self.choice.init_state][:n]
            bare_cfg = with_modules(self.config, "none")
            bare = build_controller(bare_cfg, ExperienceMemory(), self.env, self.policy)
            successes = 0
            progress = tqdm(states, desc=f"warm-up {task_key(task)}", unit="episode")
            for k, state in enumerate(progress):
                self.page.memory.show_progress(k, len(states), f"warming up: episode {k + 1}/{len(states)}…")
                seed = episode_seed(self.choice.suite, task.task_id, state, self.choice.seed)
                result, delta = run_episode_delta(
                    self.env, self.policy, bare, task.task_id, state, seed, env_name=self.options.env_name
                )
                if result.outcome == "success":
                    self.memory.merge(delta)
                    successes += 1
            self.page.memory.show_progress(len(states), len(states), "")
            self.memory.save(self.memory_path)
            self.controller.set_memory(self.memory)
            self._show_memory(f"warm-up: {successes}/{len(states)} bare episodes succeeded; saved")
            self.start_episode()  # the env was used by the warm-up: begin the chosen episode again
            return successes

    @on_worker
    def clear_memory(self) -> None:
        with self._lock:
            self.memory = ExperienceMemory()
            self.controller.set_memory(self.memory)
            self._show_memory("cleared (the file is kept until the next warm-up)")

    @on_worker
    def reload_memory(self) -> None:
        with self._lock:
            self.memory, note = load_memory(self.memory_path)
            self.controller.set_memory(self.memory)
            self._show_memory(note)

    def needs_warm_up(self) -> bool:
        key = task_key(find_task(self.env, self.choice.task_id))
        return self.memory.num_images(key) == 0

    # -- GUI side: enqueue for the worker -------------------------------------------------------

    def play(self) -> None:
        def go() -> None:
            if self.episode is not None and self.episode.done:
                self.start_episode()
            self.playing = True

        self._submit(go)

    def pause(self) -> None:
        self.playing = False
        self._submit(lambda: self.view.flush(plots=True))

    def set_speed(self, steps_per_s: float) -> None:
        self.speed = max(0.0, float(steps_per_s))

    def request_step(self) -> None:
        self.playing = False
        self._submit(self.step)

    def request_reset(self) -> None:
        self.playing = False
        self._submit(self.start_episode)

    def request_rerun(self) -> None:
        def go() -> None:
            self.rerun()
            self.playing = True

        self._submit(go)

    def request_choice(self, **changes) -> None:
        self._submit(lambda: self.choose(**changes))

    def request_warm_up(self) -> None:
        self.playing = False
        self._submit(self.warm_up)

    def request_clear_memory(self) -> None:
        self._submit(self.clear_memory)

    def request_reload_memory(self) -> None:
        self._submit(self.reload_memory)

    # -- worker ---------------------------------------------------------------------------------

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Block until every queued job has run (for tests and benchmarks)."""
        done = threading.Event()
        self._submit(done.set)
        if not done.wait(timeout):
            raise TimeoutError(f"session worker still busy after {timeout} s")

    def close(self) -> None:
        if self._closed.is_set():
            return
        self.playing = False
        self._call(self._close_env)
        self._closed.set()
        self._worker.join(timeout=10)

    def _close_env(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    def _submit(self, job: Callable[[], None]) -> None:
        self._jobs.put(job)

    def _call(self, fn: Callable[[], object]) -> object:
        """Run `fn` on the worker and return its result, re-raising its exception here."""
        if self._closed.is_set():
            raise RuntimeError("the session is closed")
        future: Future = Future()

        def job() -> None:
            try:
                future.set_result(fn())
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                future.set_exception(exc)

        self._submit(job)
        return future.result()

    def _loop(self) -> None:
        next_step = time.perf_counter()
        while not self._closed.is_set():
            active = self.playing and self.episode is not None and not self.episode.done
            wait = max(0.0, next_step - time.perf_counter()) if active else 0.05
            try:
                job = self._jobs.get(timeout=wait) if wait > 0 else self._jobs.get_nowait()
            except queue.Empty:
                job = None
            if job is not None:
                self._run(job)
                continue
            if active:
                next_step = time.perf_counter() + (1.0 / self.speed if self.speed > 0 else 0.0)
                self._run(self.step)

    def _run(self, job: Callable[[], None]) -> None:
        try:
            job()
        except Exception as exc:  # noqa: BLE001 - show it on the page; the app keeps running
            self.playing = False
            self.page.outcome.content = f"**error:** {type(exc).__name__}: {exc}"

    # -- internals ------------------------------------------------------------------------------

    def _finish(self) -> None:
        self.playing = False
        result = self.episode.result
        if self.options.learn_online and result.outcome == "success":
            self.memory.merge(self.episode.memory_delta())
            self.memory.save(self.memory_path)
            self.controller.set_memory(self.memory)
            self._show_memory("learned from this success; saved")
        self.page.recording.show(self._recording_path(), self.record_mode)

    def _recording_path(self) -> str | None:
        path = getattr(self.recorder, "path", None)
        return None if path is None or not Path(path).exists() else str(path)

    def _show_memory(self, note: str) -> None:
        key = task_key(find_task(self.env, self.choice.task_id))
        text = memory_summary(self.memory, key, self.memory_path)
        self.page.memory.show(text + (f"  \n_{note}_" if note else ""))
