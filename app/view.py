"""`AppView`: the page's `EpisodeObserver`, the only code that writes widgets. It turns each record
into scene, gauge, image, plot and log updates, keeps the records so the timeline can show any
earlier step (the simulation is never touched), and shows what the session reports."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import viser

from app.events import LogLine, add_knob_line, record_lines
from app.gauges import Thresholds
from app.history import History
from app.images import NO_IMAGE, NO_IMAGE_YET, not_checked
from app.layout import Page
from app.scene_view import SceneView
from app.step_rate import StepRate
from app.tune_view import would_stop
from app.view_runs import KeptRuns
from app.view_text import (
    LEGEND,
    KeptRun,
    episode_state,
    memory_summary,
    modules_of,
    outcome_line,
    runs_html,
    score_note,
    state_badge,
)
from sct_core.config import SCTConfig
from sct_core.envs.base import TaskSpec
from sct_core.events import EventKind
from sct_core.memory import ExperienceMemory
from sct_core.records import EpisodeMeta, EpisodeResult, StepRecord, end_step

# While playing, the page gets the latest step at most this often (single steps, pauses and ends
# draw everything: `flush`). Each scene update makes viser's client render frames for 250 ms, which
# under software WebGL hold the page's main thread (clicks wait: docs/app.md, "Latency"); gauges
# and the camera render no 3-D frame, so they keep a faster pace. Plots resend whole series.
SCENE_HZ = 1.0
GUI_INTERVAL_S = 0.1
PLOT_INTERVAL_S = 0.5


class Throttle:
    """True from `ready(now)` at most once per `interval` seconds (the clock is passed in)."""

    def __init__(self, interval: float):
        self.interval = float(interval)
        self._last = -math.inf

    def ready(self, now: float) -> bool:
        if now - self._last < self.interval:
            return False
        self._last = now
        return True


class AppView(KeptRuns):
    """Created once per server; called only from the session's loop thread (`app.worker`)."""

    def __init__(
        self,
        server: viser.ViserServer,
        page: Page,
        scene_hz: float = SCENE_HZ,
        clock: Callable[[], float] = time.perf_counter,
    ):
        self.server = server
        self.clock = clock
        self.page = page
        self.scene = SceneView(server)
        self.history = History()
        self.records: list[StepRecord] = []  # the current run's, for the timeline
        self.meta: EpisodeMeta | None = None
        self.result: EpisodeResult | None = None
        self.config: SCTConfig | None = None  # the session's current knobs
        self.playing = False
        self.cursor: int | None = None  # the timeline's page step; None: follow the latest
        self.log: list[LogLine] = []
        self._knob_change: tuple | None = None  # the knob moving now (`add_knob_line`)
        self._busy: str | None = None  # what the session does instead of an episode (a warm-up)
        self._beside: str | None = None  # what runs beside the episode (a background warm-up)
        self.rate = StepRate()  # the playing speed, measured from when records arrive
        self.new_kinds: frozenset[str] = frozenset()  # kinds of the lines the last step added
        self._seen: set[EventKind] = set()  # repeated events already logged (`record_lines`)
        self.kept: list[KeptRun] = []  # earlier runs, newest first
        self.run_label = "run 1"
        self._runs = 1
        self._prefix: list[StepRecord] = []  # a fork's parent records before the fork step
        self.max_steps = 1
        self.headline = "no episode yet"
        self._scene_due: StepRecord | None = None  # the latest step not yet in the 3-D scene
        self._gui_due: StepRecord | None = None  # ... not yet in the gauges and images
        self._plots_due = False
        self._log_due = False
        self._throttles = {
            "scene": Throttle(math.inf),
            "gui": Throttle(GUI_INTERVAL_S),
            "plots": Throttle(PLOT_INTERVAL_S),
        }
        self.set_scene_hz(scene_hz)

    def set_scene_hz(self, hz: float) -> None:
        """3-D scene updates per second while playing (from the next step)."""
        if not hz > 0:
            raise ValueError(f"scene redraws per second must be > 0, got {hz}")
        self._throttles["scene"].interval = 1.0 / hz

    # -- EpisodeObserver ------------------------------------------------------------------------

    def on_episode_start(self, meta: EpisodeMeta) -> None:
        self.meta = meta
        scene, frame = meta.scene, meta.initial
        self.max_steps = int(meta.task.max_steps)
        prefix = self._prefix if meta.fork_step is not None else []
        self._prefix = []
        self.history = History.of(prefix)
        self.records = list(prefix)
        self.result = None
        self.cursor = None
        if prefix:  # a fork shares its parent's past, events included
            self.log = [line for line in self.log if line.step <= len(prefix) and line.kind != "outcome"]
        else:
            self.log = [line for line in self.log if line.kind == "warm-up"][-4:]
        self._seen = set()
        self.rate.clear()
        self.new_kinds = frozenset()
        self._scene_due = self._gui_due = None
        self._plots_due = False
        self.page.images.set_view(scene.image_view)
        if not self.scene.ensure_model(scene, frame.body_xpos, frame.body_xquat):
            self.scene.clear_overlays()
        self.headline = f"{meta.suite} task {meta.task.task_id} · init {meta.init_state} · seed {meta.seed}"
        self._show_title()
        self.page.outcome.content = " "
        self.page.gauges.clear("press Play or Step")
        self._update_plots(None)
        self._show_frame_images()
        self.scene.update_bodies(frame.body_xpos, frame.body_xquat)
        fork = meta.fork_step
        self.scene.mark_fork(prefix[-1].eef_pos if fork and prefix else None)
        if prefix:
            with self.server.atomic():
                self._draw_scene(prefix[-1], self.history)
                self._draw_gui(prefix[-1], self.history, live=True)
            self.log.append(LogLine(len(prefix), f"{self.run_label} starts here", "knob"))
        self._show_state()
        self._show_timeline()
        self._show_log()

    def on_step(self, record: StepRecord) -> None:
        self.history.add(record)
        self.records.append(record)
        lines = record_lines(record, self._seen)
        self.log.extend(lines)
        self.new_kinds = frozenset(line.kind for line in lines)
        if self.cursor is not None:  # the run moved on: the timeline follows it again
            self.cursor = None
            self._show_state()
        self._scene_due = self._gui_due = record
        self._plots_due = True
        self._log_due = self._log_due or bool(lines)
        now = self.clock()
        self.rate.add(now, len(self.records))
        self._draw(*(self._throttles[part].ready(now) for part in ("scene", "gui", "plots")))

    def flush(self, plots: bool = False) -> None:
        """Draw what the page does not show yet now (the plots too when asked)."""
        self._draw(scene=True, gui=True, plots=plots)

    def _draw(self, scene: bool, gui: bool, plots: bool) -> None:
        # Separate batches: one without scene messages renders no 3-D frame in the browser.
        if scene and self._scene_due is not None:
            record, self._scene_due = self._scene_due, None
            with self.server.atomic():
                self._draw_scene(record, self.history)
        if gui and self._gui_due is not None:
            record, self._gui_due = self._gui_due, None
            with self.server.atomic():
                self._draw_gui(record, self.history, live=True)
                self._show_timeline()
                self._show_state()  # the step and the measured speed
                if self._log_due:
                    self._log_due = False
                    self._show_log()
        if plots and self._plots_due:
            self._plots_due = False
            self._update_plots(None)

    def _update_plots(self, cursor: int | None) -> None:
        """The time series, with the timeline's `cursor` and where the current knobs would have
        stopped the run (also written as a line under the timeline)."""
        stopped = self.result is not None and self.result.self_stopped
        marker = would_stop(self.records, self.config, stopped, ended=self.result is not None)
        self.page.would_stop.content = marker.text
        self.page.plots.update(self.history, cursor, marker.step)

    def _draw_scene(self, record: StepRecord, history: History) -> None:
        self.scene.update_bodies(record.body_xpos, record.body_xquat)
        self.scene.update_paths(history.path(), history.bare_path(), history.perturbed)
        gate = history.gate_open_step
        self.scene.mark_gate(history.gate_open_pos, (gate or 0) + 1)
        self.scene.arrows.show(
            record.eef_pos,
            record.original_action,
            record.lwme.mean if record.lwme else None,
            record.final_action if record.perturbed else None,
        )

    def _draw_gui(self, record: StepRecord, history: History, live: bool) -> None:
        """Gauges and images of `record`. Live (the latest step): against the current knobs, so
        a knob moved while paused shows at once; a past step: against its own recorded values."""
        cfg = self.config
        thresholds = Thresholds.of(record)
        if cfg is not None:
            weights = tuple(float(w) for w in cfg.trajectory.weights)
            thresholds = Thresholds(thresholds.quality, thresholds.tau, weights)
            if live:
                thresholds = Thresholds(float(cfg.quality_threshold), float(cfg.tau), weights)
        gate = history.gate_open_step
        self.page.gauges.update(
            record, self.max_steps, None if gate is None else gate + 1, thresholds, score_note(history, cfg)
        )
        reason = not_checked(cfg.module_c, cfg.min_steps_before_stop) if cfg else ("not checking", "no check")
        self.page.images.update(record.images, record.termination, reason)

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.result = result
        self.log.append(
            LogLine(end_step(result), f"episode ended: {outcome_line(result).replace('**', '')}", "outcome")
        )
        self._log_due = True
        self.flush(plots=True)
        self._show_log()
        self.page.outcome.content = outcome_line(result)
        self._show_state()

    # -- the timeline: any step of the current run, from its records ---------------------------

    def show_at(self, step: int) -> None:
        """Show page step `step` (0: the reset frame) of the current run: scene, paths so far,
        gauges, camera and nearest memories, events and the plot cursor, from the stored records."""
        n = len(self.records)
        step = max(0, min(int(step), n))
        self.cursor = None if step == n else step
        history = History.of(self.records[:step])
        with self.server.atomic():
            if step == 0:
                frame = self.meta.initial
                self.scene.clear_overlays()
                self.scene.update_bodies(frame.body_xpos, frame.body_xquat)
                self.page.gauges.clear("step 0: the scene after the reset")
                self._show_frame_images()
            else:
                record = self.records[step - 1]
                self._draw_scene(record, history)
                self._draw_gui(record, history, live=step == n)
        self._show_timeline()
        self._show_log()
        self._show_state()
        self._update_plots(self.cursor)

    def _show_timeline(self) -> None:
        n = len(self.records)
        at = n if self.cursor is None else self.cursor
        finished = self.result is not None
        self.page.timeline.show(n, at, finished)
        self.page.knobs.forks.show_at(at, n, finished)

    def _show_log(self) -> None:
        self.page.timeline.show_log(self.log, self.cursor)

    # -- what the session reports ---------------------------------------------------------------

    def show_playing(self, playing: bool) -> None:
        self.playing = playing
        self.rate.clear()  # a new stretch of play is measured on its own
        self._show_state()

    def show_busy(self, text: str | None) -> None:
        """What the session does instead of an episode (loading a suite's env and policy)."""
        self._busy = text
        self._show_state()

    def _show_state(self) -> None:
        text, colour = episode_state(self.playing, self.result, self._busy)
        if self._busy is None and self.result is None and self.meta is not None:
            n = len(self.records)  # the latest step; while playing, the speed as measured
            text += f": step {n} · {self.rate.text(self.clock())}" if self.playing else f" at step {n}"
        if self.cursor is not None:
            text += f" · viewing step {self.cursor} of {len(self.records)}"
        if self._beside is not None and self._busy is None:
            text += f" · {self._beside}"
        self.page.state.content = state_badge(text, colour)
        if self.kept:
            self.page.previous.content = runs_html(self.run_label, text, self.kept)

    def show_config(self, config: SCTConfig, change: tuple[str, object, object] | None = None) -> None:
        """The session's knobs changed (or were set): header, gauges' thresholds and the log now."""
        self.config = config
        self.page.knobs.show_values(config)  # every knob widget (knobs tab, Tune tab) shows this value
        if change is not None:
            self._knob_change = add_knob_line(self.log, self._knob_change, len(self.records), *change)
            self._show_log()
        if self.meta is not None:
            self._show_title()
        if self.records and self.cursor is None:
            with self.server.atomic():
                self._draw_gui(self.records[-1], self.history, live=True)
        if self.records:
            self._update_plots(self.cursor)  # the "would stop here" marker moves with tau at once
        if self.page.tune is not None:
            self.page.tune.show(config)  # the batch curves' marker too

    def _show_title(self) -> None:
        meta = self.meta
        modules = modules_of(self.config) if self.config is not None else meta.modules
        self.page.title.content = (
            f"**{meta.task.instruction}**  \n{self.headline} · {meta.protocol} · modules {modules}  \n"
            f"{LEGEND}"
        )

    def _show_frame_images(self) -> None:
        frame, scene = self.meta.initial, self.meta.scene
        self.page.images.update({name: frame.images[name] for name in scene.camera_names[:1]}, None)

    def show_choice(self, tasks: list[TaskSpec], choice, num_init_states: int) -> None:
        c = choice
        self.page.episode.show_choice(
            tasks, c.task_id, c.init_state, num_init_states, c.seed, c.protocol, c.suite
        )

    def show_recording(self, path: str | None, mode: str) -> None:
        self.page.recording.show(path, mode)

    def show_memory(self, memory: ExperienceMemory, key: str, path: Path, note: str = "") -> None:
        text = memory_summary(memory, key, path)
        self.page.memory.show(text + (f"  \n_{note}_" if note else ""), memory.success_images(key))

    def show_warm_up(self, done: int, total: int, task_key: str) -> None:
        """Warm-up progress: `done` of `total` episodes finished (Play/Step are off meanwhile)."""
        running = done < total
        text = f"warming up `{task_key}`: episode {done + 1}/{total}…" if running else ""
        self._busy = text.replace("`", "") or None
        self._show_state()
        self.page.memory.show_progress(done, total, text)
        self.page.episode.show_busy(text if running else None, 100.0 * done / max(1, total))
        if running:
            self.log.append(LogLine(0, f"warm-up of {task_key}: episode {done + 1}/{total}", "warm-up"))
            self._show_log()

    def show_warm_up_result(self, text: str) -> None:
        self.log.append(LogLine(0, text, "warm-up"))
        self._show_log()

    def show_background_warm_up(self, done: int, total: int, task_key: str) -> None:
        """A warm-up beside the episode (`app.warmup_background`): Play / Step stay on."""
        running = done < total
        text = f"warming up {task_key} in the background: episode {done + 1}/{total}" if running else ""
        self._beside = f"{text} (steps use the memory without it until it is ready)" if running else None
        self._show_state()
        self.page.memory.show_progress(done, total, text)
        self.page.images.no_image = NO_IMAGE_YET if running else NO_IMAGE
        line = f"background warm-up of {task_key}: episode {done + 1}/{total}"
        if running and all(old.text != line for old in self.log):  # progress may repeat a count
            self.log.append(LogLine(0, line, "warm-up"))
            self._show_log()

    def show_memory_swap(self, text: str) -> None:
        """The memory changed between two steps of this run: logged at its latest step."""
        self.log.append(LogLine(len(self.records), text, "knob"))
        self._show_log()

    def show_note(self, text: str) -> None:
        """A one-line message under the gauges (e.g. why a press did nothing), after the outcome."""
        outcome = outcome_line(self.result) + "  \n" if self.result is not None else ""
        self.page.outcome.content = f"{outcome}_{text}_"

    @property
    def camera(self) -> str:
        """The camera the page shows (and saliency explains)."""
        return self.page.images.camera

    def show_saliency(self, frame) -> None:
        """The camera tile with the saliency overlay (None: the plain camera frame again)."""
        self.page.images.show_overlay(frame)

    def show_error(self, message: str) -> None:
        self.page.outcome.content = f"**error:** {message}"

    def show_replay(self, text: str) -> None:
        """What the re-simulation of an evaluated episode says (opened; matches the record or not):
        in its tab and in the event log (seen from any tab)."""
        if self.page.evaluated is not None:
            self.page.evaluated.show_status(text)
        self.log.append(LogLine(len(self.records), text.replace("`", ""), "outcome"))
        self._show_log()

    def show_forks_unavailable(self, reason: str) -> None:
        """Forks cannot be made in this session (e.g. a remote policy has no state to snapshot)."""
        self.page.timeline.forks.show_state(reason)
        self.page.knobs.forks.show_state(reason)
