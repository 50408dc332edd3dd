"""`AppView`: the page's `EpisodeObserver`. It turns each `StepRecord` into scene, gauge, image and
plot updates, and nothing else (no physics, no policy)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path

import viser

from app.history import History
from app.layout import Page
from app.scene import SceneView
from sct_core.envs.base import TaskSpec
from sct_core.memory import ExperienceMemory
from sct_core.records import EpisodeMeta, EpisodeResult, StepRecord

# While playing, the page gets the latest step at most this often (single steps, pauses and
# episode ends always draw everything: `flush`). The 3-D scene is the expensive part: each scene
# update makes viser's client render frames for the next 250 ms, and under software WebGL those
# frames hold the page's main thread, so key presses and clicks wait (docs/app.md, "Latency").
# Gauges and the camera image alone render no 3-D frame, so they keep a faster pace; the scene's
# rate is `--scene-hz`. Plots resend whole series: rarer.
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


LEGEND = (
    "<small>3-D: executed path <b style='color:#1f77b4'>blue</b> (perturbed steps "
    "<b style='color:#ff7f0e'>orange</b>), bare policy <b style='color:#969696'>grey</b>, previous run "
    "<b style='color:#9467bd'>purple</b>, gate opened <b style='color:#d62728'>red dot</b>; arrows: policy "
    "action grey, LWME mean <b style='color:#2ca02c'>green</b></small>"
)


def outcome_line(result: EpisodeResult) -> str:
    stop = ""
    if result.self_stopped:
        stop = " (self-stopped" + (", before the goal held)" if result.early_stop else ")")
    extra = f": {result.error}" if result.error else ""
    return (
        f"**{result.outcome.upper()}** after {result.steps} steps{stop}{extra}; "
        f"gate {'opened' if result.gate_activated else 'stayed closed'}, "
        f"{result.perturbed_steps} perturbed steps"
    )


def memory_summary(memory: ExperienceMemory, key: str, path: Path) -> str:
    steps, images = memory.num_steps(key), memory.num_images(key)
    note = "" if images else " — empty: press **Warm up**"
    return (
        f"**Memory** for `{key}`: {steps} success steps, {images} success images{note}  \n"
        f"{len(memory.tasks())} task(s) in `{path}`"
    )


class AppView:
    """Created once per server; the session calls it (through the runner) under its lock."""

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
        self.meta: EpisodeMeta | None = None
        self.max_steps = 1
        self.headline = "no episode yet"
        self._scene_due: StepRecord | None = None  # the latest step not yet in the 3-D scene
        self._gui_due: StepRecord | None = None  # ... not yet in the gauges and images
        self._plots_due = False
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
        self.history = History()
        self._scene_due = self._gui_due = None
        self._plots_due = False
        if not self.scene.ensure_model(scene, frame.body_xpos, frame.body_xquat):
            self.scene.clear_overlays()
        self.headline = f"{meta.suite} task {meta.task.task_id} · init {meta.init_state} · seed {meta.seed}"
        self.page.title.content = (
            f"**{meta.task.instruction}**  \n{self.headline} · {meta.protocol} · modules {meta.modules}  \n"
            f"{LEGEND}"
        )
        self.page.outcome.content = ""
        self.page.gauges.clear("press Play or Step")
        self.page.plots.update(self.history)
        self.page.images.update({name: frame.images[name] for name in scene.camera_names[:1]}, None)
        self.scene.update_bodies(frame.body_xpos, frame.body_xquat)

    def on_step(self, record: StepRecord) -> None:
        self.history.add(record)
        self._scene_due = self._gui_due = record
        self._plots_due = True
        now = self.clock()
        self._draw(*(self._throttles[part].ready(now) for part in ("scene", "gui", "plots")))

    def flush(self, plots: bool = False) -> None:
        """Draw what the page does not show yet now (the plots too when asked)."""
        self._draw(scene=True, gui=True, plots=plots)

    def _draw(self, scene: bool, gui: bool, plots: bool) -> None:
        # Separate batches: one without scene messages renders no 3-D frame in the browser.
        if scene and self._scene_due is not None:
            record, self._scene_due = self._scene_due, None
            with self.server.atomic():
                self.scene.update_bodies(record.body_xpos, record.body_xquat)
                self.scene.update_paths(self.history.path(), self.history.bare_path(), self.history.perturbed)
                self.scene.mark_gate(self.history.gate_open_pos, self.history.gate_open_step or 0)
                self.scene.show_actions(
                    record.eef_pos, record.original_action, record.lwme.mean if record.lwme else None
                )
        if gui and self._gui_due is not None:
            record, self._gui_due = self._gui_due, None
            with self.server.atomic():
                self.page.gauges.update(record, self.max_steps, self.history.gate_open_step)
                self.page.images.update(record.images, record.termination)
        if plots and self._plots_due:
            self._plots_due = False
            self.page.plots.update(self.history)

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.flush(plots=True)
        self.page.outcome.content = outcome_line(result)

    # -- what the session reports ---------------------------------------------------------------

    def show_choice(self, tasks: list[TaskSpec], choice, num_init_states: int) -> None:
        c = choice
        self.page.episode.show_choice(
            tasks, c.task_id, c.init_state, num_init_states, c.seed, c.protocol, c.suite
        )

    def show_recording(self, path: str | None, mode: str) -> None:
        self.page.recording.show(path, mode)

    def show_memory(self, memory: ExperienceMemory, key: str, path: Path, note: str = "") -> None:
        text = memory_summary(memory, key, path)
        self.page.memory.show(text + (f"  \n_{note}_" if note else ""))

    def show_progress(self, done: int, total: int, text: str) -> None:
        self.page.memory.show_progress(done, total, text)

    def show_error(self, message: str) -> None:
        self.page.outcome.content = f"**error:** {message}"

    # -- extras ---------------------------------------------------------------------------------

    def show_previous_run(self) -> None:
        """Keep this run's path on screen as the comparison for the next (re-)run."""
        self.scene.show_previous(self.history.path() if len(self.history) else None)
