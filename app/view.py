"""`AppView`: the page's `EpisodeObserver`. It turns each `StepRecord` into scene, gauge, image and
plot updates, and nothing else (no physics, no policy)."""

from __future__ import annotations

import time

import viser

from app.history import History
from app.layout import Page
from app.scene import SceneView
from sct_core.envs.base import Env
from sct_core.records import EpisodeMeta, EpisodeResult, StepRecord

# The browser, not physics, is the bottleneck (software WebGL on a small machine): while playing,
# the page is redrawn at most this often with the latest step, however fast the episode runs.
# Single steps, pauses and episode ends always draw (`flush`). Plots resend whole series: rarer.
DRAW_INTERVAL_S = 0.1
PLOT_INTERVAL_S = 0.5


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


class AppView:
    """Created once per server; the session calls it (through the runner) under its lock."""

    def __init__(self, server: viser.ViserServer, page: Page):
        self.server = server
        self.page = page
        self.scene = SceneView(server)
        self.history = History()
        self.meta: EpisodeMeta | None = None
        self.max_steps = 1
        self.headline = "no episode yet"
        self._pending: StepRecord | None = None
        self._last_draw = 0.0
        self._last_plot = 0.0

    # -- EpisodeObserver ------------------------------------------------------------------------

    def on_episode_start(self, meta: EpisodeMeta, env: Env) -> None:
        self.meta = meta
        self.max_steps = int(meta.task.max_steps)
        self.history = History()
        self._pending = None
        if not self.scene.ensure_model(env.model, env.data, robosuite=meta.env == "libero"):
            self.scene.clear_overlays()
        self.headline = f"{meta.suite} task {meta.task.task_id} · init {meta.init_state} · seed {meta.seed}"
        self.page.title.content = (
            f"**{meta.task.instruction}**  \n{self.headline} · {meta.protocol} · modules {meta.modules}  \n"
            f"{LEGEND}"
        )
        self.page.outcome.content = ""
        self.page.gauges.clear("press Play or Step")
        self.page.plots.update(self.history)
        self.page.images.update({name: env.render(name) for name in env.camera_names[:1]}, None)
        self.scene.update_bodies(env.data.xpos, env.data.xquat)

    def on_step(self, record: StepRecord) -> None:
        self.history.add(record)
        self._pending = record
        if time.perf_counter() - self._last_draw >= DRAW_INTERVAL_S:
            self.flush()

    def flush(self, plots: bool = False) -> None:
        """Draw the latest step now if it is not on the page yet (and the plots when asked)."""
        record, self._pending = self._pending, None
        if record is None:
            if plots:
                self.page.plots.update(self.history)
            return
        self._last_draw = time.perf_counter()
        with self.server.atomic():
            self.scene.update_bodies(record.body_xpos, record.body_xquat)
            self.scene.update_paths(self.history.path(), self.history.bare_path(), self.history.perturbed)
            self.scene.mark_gate(self.history.gate_open_pos, self.history.gate_open_step or 0)
            self.scene.show_actions(
                record.eef_pos, record.original_action, record.lwme.mean if record.lwme else None
            )
            self.page.gauges.update(record, self.max_steps, self.history.gate_open_step)
            self.page.images.update(record.images, record.termination)
            if plots or self._last_draw - self._last_plot >= PLOT_INTERVAL_S:
                self.page.plots.update(self.history)
                self._last_plot = self._last_draw

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.flush(plots=True)
        self.page.outcome.content = outcome_line(result)

    # -- extras ---------------------------------------------------------------------------------

    def show_previous_run(self) -> None:
        """Keep this run's path on screen as the comparison for the next (re-)run."""
        self.scene.show_previous(self.history.path() if len(self.history) else None)
