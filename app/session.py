"""The app's session: it owns the run's stack (built by `sct_core.stack`), the memory and the current
episode, and runs on one thread (`app.worker`, as mjviser's viewer owns its loop): play loop,
steps, forks, knob changes, warm-up. The page's widgets reach it only through `app.requests`; what
the page shows is written by `AppView` alone, from this thread. A slider thus never races a step:
its change lands between two steps and applies from the next one."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from app.choice import KNOB_LABELS, EpisodeChoice, SessionOptions
from app.from_eval import RecordNote, ReplayCheck
from app.recording_thread import RecorderThread
from app.requests import Requests
from app.saliency import SaliencyOverlay, unsupported
from app.session_forks import SessionForks
from app.session_memory import SessionMemory
from app.view import AppView
from app.worker import Worker, on_worker
from sct_core.config import (
    SCTConfig,
    config_from_dict,
    get_path,
    replace_path,
    with_modules,
)
from sct_core.episode_snapshot import EpisodeSnapshot
from sct_core.episode_states import load_states
from sct_core.evaluation.evaluated_episodes import find_episode, open_record, prepare, round_memory, run_spec
from sct_core.memory import ExperienceMemory
from sct_core.recorded_episode import RecordedEpisode
from sct_core.records import EpisodeResult, StepRecord, page_step
from sct_core.runner import Episode
from sct_core.stack import Stack, build_stack, load_memory


class Session(SessionMemory, SessionForks):
    def __init__(self, options: SessionOptions, choice: EpisodeChoice, config: SCTConfig):
        self.options = options
        self.view: AppView | None = None  # see attach(): the page is built with this session as its Controls
        self.choice, self.config = choice, config
        self.stack: Stack | None = None
        self.episode: Episode | None = None
        self.memory = ExperienceMemory()
        self.memory_path = Path()
        self._playing = False
        self.pause_on: set[str] = set()  # log-line kinds that pause playback ("gate", "stop", "goal")
        # snapshots[k]: the run before its step k (0-based), with the episode it was taken from
        # (a fork's first steps are its parent's); what the fork buttons continue
        self.snapshots: list[tuple[Episode, EpisodeSnapshot]] = []
        self.fork_unavailable = ""  # why snapshots cannot be taken ("" when they can)
        self.bare = False  # the current run is a "Without SCT" branch: its modules stay off
        # (eval folder, episode id, row, re-simulate?) of the evaluated episode shown (`--from`):
        # Reset and Re-run replay its record again, or re-simulate it with the current knobs
        self.replay_of: tuple[Path, str, str, bool] | None = None
        self.speed = 20.0  # steps per second; 0 = as fast as possible
        self.steps_run = 0
        self.warm_up_beside = False  # a task change's warm-up runs in the background (set at the app's start)
        self.saliency = SaliencyOverlay()
        self.worker = Worker(self.step, self._stepping, self._period, self._show_error)
        self.requests = Requests(self)  # what the page's widgets call (`app.panels.Controls`)

    def attach(self, view: AppView) -> None:
        self.view = view
        view.show_config(self.config)

    @property
    def playing(self) -> bool:
        return self._playing

    def _set_playing(self, value: bool) -> None:
        changed = bool(value) != self._playing
        self._playing = bool(value)
        if changed and self.view is not None:
            self.view.show_playing(self._playing)

    def _stepping(self) -> bool:
        return self._playing and self.episode is not None and not self.episode.done

    def _period(self) -> float:
        return 1.0 / self.speed if self.speed > 0 else 0.0

    @property
    def record_mode(self) -> str:
        return self.options.spec.record

    # -- synchronous operations (worker thread or tests) ----------------------------------------

    @on_worker
    def open(self) -> None:
        """Build the stack (env, policy, controller, recorder) and memory for `choice.suite`;
        start a paused episode."""
        self.cancel_background_warm_up()
        self._close_stack()
        if self.view is not None:
            self.view.show_busy(f"loading {self.choice.suite}: building the env, policy and memory")
        self.memory_path = self.options.memory_path(self.choice.suite)
        self.memory, note = load_memory(self.memory_path)
        spec = self.options.spec.replace(suite=self.choice.suite)
        try:
            self.stack = build_stack(spec, memory=self.memory)
            if self.stack.recorder is not None:  # its per-step work beside the loop, not in it
                self.stack.recorder = RecorderThread(self.stack.recorder)
            self._show_memory(note)
            if self.view is not None:  # LIBERO builds its scene at the first reset: seconds
                self.view.show_busy(f"loading {self.choice.suite}: the first reset and the 3-D view")
            self.start_episode()
        finally:
            if self.view is not None:
                self.view.show_busy(None)

    @on_worker
    def start_episode(self) -> None:
        """A fresh episode for the current choice and config, paused before its first step."""
        self.stack.controller.update_config(self.config)
        recorder = self.stack.recorder
        observers = (self.view,) + ((recorder,) if recorder is not None else ())
        c = self.choice
        self.bare = False
        self.view.show_config(self.config)
        if self.replay_of is not None:
            self.episode = self._replayed(observers)
        else:
            self.episode = self.stack.episode(
                c.task_id, c.init_state, c.seed, observers=observers, protocol=c.protocol
            )
        self.view.show_choice(self.stack.tasks(), c, self.episode.task.num_init_states)
        self.episode.start()
        self.snapshots = []
        self._snapshot()
        self.view.show_recording(self._recording_path(), self.record_mode)
        if self.episode.done:
            self._finish()

    @on_worker
    def step(self) -> StepRecord | None:
        """One control step of the current episode (None when it is finished)."""
        if self.episode is None:
            return None
        if self.episode.done:
            self.view.show_note("The episode has ended: Step does nothing; press Reset, Re-run or Play.")
            return None
        acted_on = self.episode.obs
        record = self.episode.step()
        self.steps_run += 1
        self._snapshot()
        paused_by = self.pause_on & self.view.new_kinds
        if self.episode.done:
            self._finish()
        elif paused_by and self.playing:
            self._set_playing(False)
            self.view.flush(plots=True)
            self.view.show_note(
                f"Paused at step {page_step(record.step)}: {', '.join(sorted(paused_by))} event."
            )
        elif not self.playing:
            self.view.flush(plots=True)  # a single step is always shown at once
        if self.saliency.on:  # after the view drew the step, so the overlay is what stays
            self._show_saliency(acted_on, force=not self.playing)
        return record

    @on_worker
    def run_to_end(self) -> EpisodeResult:
        while not self.episode.done:
            self.step()
        return self.episode.result

    @on_worker
    def rerun(self) -> None:
        """Same initial state and seed with the current settings; the old path stays for comparison."""
        self.view.show_previous_run()
        self.start_episode()

    @on_worker
    def choose(self, **changes) -> None:
        """Switch suite / task / initial state / seed / protocol and start that episode paused."""
        new = dataclasses.replace(self.choice, **changes)
        suite_changed = new.suite != self.choice.suite
        if suite_changed and "task_id" not in changes:
            new = dataclasses.replace(new, task_id=0)  # another suite starts at its first task
        if (suite_changed or new.task_id != self.choice.task_id) and "init_state" not in changes:
            new = dataclasses.replace(new, init_state=0)
        task_changed = suite_changed or new.task_id != self.choice.task_id
        if new == self.choice:
            return  # a widget re-sending its value (e.g. when a page connects) changes nothing
        self.choice = new
        was_replay, self.replay_of = self.replay_of is not None, None
        self._set_playing(False)
        if task_changed:
            self.cancel_background_warm_up()  # its memory is another task's
        if suite_changed:
            self.open()
        else:
            if task_changed or was_replay:  # the page showed the re-simulated episode's memory
                self._show_memory("")
            self.start_episode()
        if task_changed and self.options.warmup_episodes > 0 and self.needs_warm_up():
            if self.warm_up_beside:  # as on start: a task without success images gets them first
                self.warm_up_in_background()
            else:
                self.warm_up()

    @on_worker
    def open_evaluated(
        self, folder: Path, episode_id: str, row: str | None = None, resimulate: bool = False
    ) -> None:
        """Show an evaluated episode of a `vla-sct eval` folder (`--from`), paused before its first
        step, the current run beside it: its recorded states replayed (exact on any machine), or
        with `resimulate` (or when the run kept no states) re-simulated with its recorded knobs,
        seed and round memory, the page saying at its end whether outcome and steps match."""
        line = find_episode(folder, episode_id, row)
        run_spec(folder, line)  # what cannot be rebuilt (settings, round memory) fails here,
        round_memory(folder, line)  # before the page changes
        if line.get("states") and not resimulate:
            states = line["states"]
            load_states(Path(folder) / states["file"], states["sha256"])  # a changed file: here
        self._set_playing(False)
        self.replay_of = None
        if line["suite"] != self.choice.suite:
            self.choice = dataclasses.replace(self.choice, suite=line["suite"])
            self.open()
        self.choice = EpisodeChoice(
            line["suite"], line["task_id"], line["init_state"], line["seed"], line["protocol"]
        )
        self.config = config_from_dict(line["config"])
        recorded = bool(line.get("states")) and not resimulate
        self.replay_of = (Path(folder), episode_id, line["row"], not recorded)
        how = "as recorded" if recorded else "re-simulated"
        self.view.begin_replay(f"{line['row']} #{line['index']}, {how}")
        self.start_episode()

    def _replayed(self, observers: tuple) -> Episode | RecordedEpisode:
        """The evaluated episode `replay_of` on this stack: its record, or re-simulated with the
        current knobs."""
        folder, episode_id, row, resimulate = self.replay_of
        if not resimulate:
            line = find_episode(folder, episode_id, row)
            note = RecordNote(self.view, line)
            record = open_record(folder, episode_id, row=row, stack=self.stack, observers=(*observers, note))
            if record is not None:
                key = self.stack.task(self.choice.task_id).key
                memory_note = f"the memory round {line['round']} of row {row} started from (a fork's)"
                self.view.show_memory(round_memory(folder, line), key, folder, memory_note)
                return record
        checker = ReplayCheck(self.view)
        replay = prepare(folder, episode_id, row=row, stack=self.stack, observers=(*observers, checker))
        replay.episode.controller.update_config(self.config)  # as recorded unless a knob moved
        checker.replay = replay
        key, line = self.stack.task(self.choice.task_id).key, replay.recorded
        note = f"the memory round {line['round']} of row {row} started from (the re-simulated episode's)"
        self.view.show_memory(replay.episode.controller.memory, key, folder, note)
        return replay.episode

    @on_worker
    def set_saliency(self, on: bool, dim: int) -> None:
        """Saliency overlay on/off and its action dimension (local torch policies only)."""
        reason = unsupported(self.stack.policy) if on and self.stack is not None else None
        self.saliency.on, self.saliency.dim = on and reason is None, int(dim)
        if reason:
            self.view.show_note(reason)
        self._show_saliency(self.episode.obs if self.episode else None, force=True)

    def _show_saliency(self, obs, force: bool) -> None:
        if not self.saliency.on:
            self.view.show_saliency(None)
            return
        frame = self.saliency.compute(self.stack.policy, obs, self.view.camera, force=force)
        if frame is not None:
            self.view.show_saliency(frame)

    @on_worker
    def set_param(self, path: str, value: object) -> SCTConfig:
        """Change one SCT knob (dotted config path); the controller uses it from the next step."""
        old = get_path(self.config, path)
        self.config = replace_path(self.config, path, value)
        if self.stack is not None:
            self.stack.controller.update_config(self.config)
        own = self.episode.controller if self.episode is not None else None
        if own is not None and own is not getattr(self.stack, "controller", None):
            own.update_config(self.run_config())  # a fork has its own (a replayed record none)
        new = get_path(self.config, path)
        if self.view is not None:
            label = KNOB_LABELS.get(path, path)
            self.view.show_config(self.run_config(), (label, old, new) if new != old else None)
        return self.config

    def run_config(self) -> SCTConfig:
        """The knobs as the current run uses them: a "Without SCT" branch keeps its modules off."""
        return with_modules(self.config, "none") if self.bare else self.config

    @on_worker
    def set_pause_on(self, kind: str, on: bool) -> None:
        """Pause playback at a step whose log has a line of this kind ("gate", "stop", "goal")."""
        (self.pause_on.add if on else self.pause_on.discard)(kind)

    # -- playback (on the worker: `app.requests` hands the page's clicks here) -------------------

    @on_worker
    def play(self) -> None:
        if self.episode is not None and self.episode.done:
            self.start_episode()
        self._set_playing(True)

    @on_worker
    def pause(self) -> None:
        self._set_playing(False)
        self.view.flush(plots=True)

    @on_worker
    def set_speed(self, steps_per_s: float) -> None:
        self.speed = max(0.0, float(steps_per_s))

    def pause_and(self, job: Callable[[], object]) -> object:
        """Stop playing, then `job` (a reset, a scrub, a warm-up: what the user wants to look at)."""
        self._set_playing(False)
        return job()

    def pause_and_step(self) -> None:
        self.pause_and(self.step)

    def rerun_and_play(self) -> None:
        self.rerun()
        self._set_playing(True)

    def wait_idle(self, timeout: float = 30.0) -> None:
        """Block until every queued job has run (for tests and benchmarks)."""
        self.worker.wait_idle(timeout)

    def close(self) -> None:
        def last() -> None:
            self._set_playing(False)
            self.cancel_background_warm_up()
            self._close_stack()

        self.worker.close(last)

    def _close_stack(self) -> None:
        if self.stack is not None:
            if self.stack.recorder is not None:  # an episode opened but never stepped leaves no file
                self.stack.recorder.close(drop_empty=True)
            self.stack.close()
            self.stack = None

    def _show_error(self, exc: Exception) -> None:
        self._set_playing(False)
        self.view.show_error(f"{type(exc).__name__}: {exc}")

    # -- internals ------------------------------------------------------------------------------

    def _finish(self) -> None:
        self._set_playing(False)
        result = self.episode.result
        replayed = getattr(self.episode, "replayed", False)  # a replayed record teaches nothing new
        if self.options.learn_online and result.outcome == "success" and not replayed:
            self.memory.merge(self.episode.memory_delta())
            self.memory.save(self.memory_path)
            self.stack.controller.set_memory(self.memory)
            self._show_memory("learned from this success; saved")
        self.view.show_recording(self._recording_path(), self.record_mode)

    def _recording_path(self) -> str | None:
        path = getattr(self.stack.recorder, "path", None)
        return None if path is None or not Path(path).exists() else str(path)
