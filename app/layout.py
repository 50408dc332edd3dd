"""Builds every widget of the page once, in reading order: what happened (title, gauges, images),
the timeline and event log, what to do (tabs: episode, SCT knobs, memory and recording), then the
time series."""

from __future__ import annotations

from dataclasses import dataclass

import viser

from app.gauges import GaugesView
from app.images import ImagesView
from app.panels import Controls, EpisodePanel, KnobsPanel, MemoryPanel, RecordingPanel, TimelinePanel
from app.plots import PlotsView
from sct_core.config import SCTConfig

# Keys pressed on a panel control stay in the panel: viser's camera listens for arrow keys (orbit)
# and WASDQE on `document` and skips only <input>/<textarea>/<select>, so a focused Mantine slider
# (a <div role="slider">) also turned the 3-D view. A bubbling listener on <body> runs after React
# (which handles events at its root, inside <body>) and before `document`; it stops keys whose
# target is inside the control panel. viser has no API for page scripts; an <img> whose load fails
# runs its onerror handler when the HTML is inserted, once per page (guarded).
_GUARD_JS = (
    "if(!window.__vlaSctKeys){window.__vlaSctKeys=1;"
    "var f=function(e){var t=e.target;"
    "if(t&&t.closest&&t.closest('[role=slider],[role=tab],[role=combobox],button,input,select,textarea'))"
    "e.stopPropagation();};"
    "document.body.addEventListener('keydown',f);document.body.addEventListener('keyup',f);}"
)
KEY_GUARD_HTML = f'<img src="data:," alt="" style="display:none" onerror="{_GUARD_JS}">'


@dataclass
class Page:
    title: viser.GuiMarkdownHandle
    state: viser.GuiHtmlHandle
    gauges: GaugesView
    images: ImagesView
    outcome: viser.GuiMarkdownHandle
    previous: viser.GuiMarkdownHandle
    timeline: TimelinePanel
    episode: EpisodePanel
    knobs: KnobsPanel
    memory: MemoryPanel
    recording: RecordingPanel
    plots: PlotsView


def build_page(
    server: viser.ViserServer, controls: Controls, cfg: SCTConfig, suites: tuple[str, ...], suite: str
) -> Page:
    gui = server.gui
    gui.configure_theme(control_layout="fixed", control_width="large", dark_mode=False, show_logo=False)
    gui.add_html(KEY_GUARD_HTML)
    title = gui.add_markdown("**vla-sct**: starting…")
    state = gui.add_html(" ")
    gauges = GaugesView(server)
    images = ImagesView(server)
    outcome = gui.add_markdown(" ")
    previous = gui.add_markdown(" ")
    with gui.add_folder("Timeline and events", expand_by_default=True):
        timeline = TimelinePanel(server, controls)
    tabs = gui.add_tab_group()
    with tabs.add_tab("Episode", viser.Icon.PLAYER_PLAY):
        episode = EpisodePanel(server, controls, suites, suite)
    with tabs.add_tab("SCT knobs", viser.Icon.ADJUSTMENTS):
        knobs = KnobsPanel(server, controls, cfg)
    with tabs.add_tab("Memory", viser.Icon.DATABASE):
        memory = MemoryPanel(server, controls)
        recording = RecordingPanel(server)
    with gui.add_folder("Time series", expand_by_default=True):
        plots = PlotsView(server)
    return Page(
        title, state, gauges, images, outcome, previous, timeline, episode, knobs, memory, recording, plots
    )
