"""The compare view (`vla-sct app --compare RUN_A RUN_B`, or two episodes of one run): two evaluated
episodes on one timeline, from their records only (`sct_core.evaluation.compare_records`): both
scenes side by side, the step where their executed actions first differ marked on the scrubber,
the per-step action difference and both sides' gate and scores overlaid, and a solo switch. A
side whose folder kept no states shows its traces and says its scene is not recorded; it is
re-simulated only when **Re-simulate** is pressed.

Threads: viser's callbacks only queue work; one worker thread loads records (the replay env's
render context is its thread's) and writes every widget."""

from __future__ import annotations

import html
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import viser

from app.compare_plots import ComparePlots
from app.compare_scene import TwinScene
from app.episode_labels import episode_label
from sct_core.evaluation.compare_records import (
    EnvPool,
    Track,
    first_difference,
    load_track,
    resimulated_track,
)
from sct_core.evaluation.flips import read_run_episodes

SOLO = ("both", "A", "B")
AT_INTERVENTION = "intervention"  # open a pair at the first step where B's SCT acted
AT_DIFFERENCE = "difference"  # open a pair at the step where A's and B's actions first differ


def difference_text(a: Track, b: Track) -> tuple[int | None, str]:
    """(first differing step, 0-based or None, the sentence the page shows for it)."""
    if a.actions is None or b.actions is None:
        acted = ", ".join(
            f"in {side} at step {t + 1}" if t is not None else f"never in {side}"
            for side, t in (("A", a.first_intervention()), ("B", b.first_intervention()))
        )
        return (
            None,
            f"actions not recorded for both (traces only): first difference unknown; SCT first acted {acted}",
        )
    step = first_difference(a.actions, b.actions)
    if step is None:
        return None, f"the executed actions are the same in all {len(a.actions)} steps"
    ended = [side for side, t in (("A", a), ("B", b)) if len(t.actions) == step]
    where = f" ({ended[0]} ends there)" if ended else ""
    return step, f"actions first differ at **step {step + 1}**{where}"


def source_text(side: str, track: Track) -> str:
    return f"**{side}** `{html.escape(track.line['episode_id'])}`: {html.escape(track.note)}"


def where_text(track: Track, step: int) -> str:
    """Where a side is at the page's step: "after step 24 of 60" / "ended after 57 steps"."""
    if step > track.length:
        return f"ended after {track.length} steps"
    return f"after step {step} of {track.length}" if step else f"after the reset (of {track.length} steps)"


class ComparePanel:
    """The compare controls, plots and 3-D view of one server (built inside the caller's GUI
    context)."""

    def __init__(self, server: viser.ViserServer, runs: tuple[Path, Path]):
        gui = server.gui
        self.server, self.runs = server, (Path(runs[0]), Path(runs[1]))
        self.episodes = tuple(read_run_episodes(r) for r in self.runs)
        self.by_label = tuple({episode_label(e): e for e in eps} for eps in self.episodes)
        where = (
            f"`{self.runs[0]}`" if self.runs[0] == self.runs[1] else f"A `{self.runs[0]}`, B `{self.runs[1]}`"
        )
        gui.add_markdown(f"**Compare** two episodes of {html.escape(where)}")
        self.choice = tuple(
            gui.add_dropdown(f"Episode {side}", tuple(labels))
            for side, labels in zip("AB", self.by_label, strict=True)
        )
        self.first = gui.add_markdown(" ")
        self.sources = gui.add_markdown(" ")
        self.resimulate = gui.add_button(
            "Re-simulate the scenes", hint="run the unrecorded side(s) again: not the record", visible=False
        )
        self.solo = gui.add_dropdown("Solo", SOLO, initial_value="both", hint="show one side only")
        self._timeline_box = gui.add_folder("Timeline", expand_by_default=True)
        self.timeline = self._new_timeline(1, (), 0)
        with self._timeline_box:
            self.where = gui.add_markdown(" ")
        self.scene = TwinScene(server)
        self.plots = ComparePlots(server)
        self.tracks: dict[str, Track] = {}
        self.first_diff: int | None = None
        self.error = ""
        self._envs = EnvPool()
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="vla-sct-compare")
        self._loading = False  # set while the worker changes the pickers itself
        for i, dropdown in enumerate(self.choice):
            dropdown.on_update(lambda _, i=i: self._picked())
        self.solo.on_update(lambda _: self.submit(self.draw))
        self.resimulate.on_click(lambda _: self.submit(self._resimulate))

    # -- requests (any thread) ------------------------------------------------------------------

    def submit(self, fn, *args):
        return self._worker.submit(self._guarded, fn, *args)

    def wait_idle(self, timeout: float = 120.0) -> None:
        self.submit(lambda: None).result(timeout)

    def open_pair(self, line_a: dict, line_b: dict, step: int | str = 0):
        """Show `line_a` (of run A) against `line_b` (of run B) at the page's `step`
        (`AT_INTERVENTION`: where B's SCT first acted; `AT_DIFFERENCE`: where their executed
        actions first differ, 0 when they never do or are not recorded)."""
        return self.submit(self._open, line_a, line_b, step)

    def close(self) -> None:
        self.submit(self._envs.close)
        self._worker.shutdown(wait=True)

    # -- worker ---------------------------------------------------------------------------------

    def _guarded(self, fn, *args) -> None:
        try:
            fn(*args)
        except (ValueError, OSError) as exc:  # a damaged or changed record: one line on the page
            self.error = f"{type(exc).__name__}: {exc}"
            self.first.content = f"cannot show this pair: {html.escape(str(exc))}"

    def _picked(self) -> None:
        if self._loading:
            return
        lines = [labels.get(d.value) for labels, d in zip(self.by_label, self.choice, strict=True)]
        if None not in lines:
            self.submit(self._open, lines[0], lines[1], self.timeline.value)

    def _open(self, line_a: dict, line_b: dict, step: int | str) -> None:
        self.error = ""
        self.first.content = "loading the records…"
        self._loading = True
        try:
            for dropdown, line in zip(self.choice, (line_a, line_b), strict=True):
                dropdown.value = episode_label(line)
        finally:
            self._loading = False
        self.tracks = {
            side: load_track(run, line, self._envs)
            for side, run, line in zip("AB", self.runs, (line_a, line_b), strict=True)
        }
        self._show(step)

    def _resimulate(self) -> None:
        for side, run in zip("AB", self.runs, strict=True):
            if self.tracks.get(side) is not None and self.tracks[side].frames is None:
                self.first.content = f"re-simulating {side}…"
                try:
                    self.tracks[side] = resimulated_track(run, self.tracks[side].line)
                except Exception as exc:  # noqa: BLE001 - a folder that cannot rebuild it: one line
                    self.error = f"cannot re-simulate {side}: {type(exc).__name__}: {exc}"
                    self.first.content = html.escape(self.error)
                    return
        self._show(self.timeline.value)

    def _show(self, step: int | str) -> None:
        a, b = self.tracks["A"], self.tracks["B"]
        self.first_diff, text = difference_text(a, b)
        self.first.content = text
        self.sources.content = "<br>".join(source_text(s, self.tracks[s]) for s in "AB")
        self.resimulate.visible = any(t.frames is None for t in (a, b))
        length = max(a.length, b.length, 1)
        if step == AT_INTERVENTION:
            acted = b.first_intervention()
            step = 0 if acted is None else acted + 1
        elif step == AT_DIFFERENCE:
            step = 0 if self.first_diff is None else self.first_diff + 1
        marks = []
        if self.first_diff is not None:
            marks.append((self.first_diff + 1, f"≠ {self.first_diff + 1}"))
        for side, track in (("A", a), ("B", b)):
            acted = track.first_intervention()
            if acted is not None and acted != self.first_diff:
                marks.append((acted + 1, f"{side} SCT"))
        self.timeline = self._new_timeline(length, marks, min(int(step), length))
        self.draw()

    def _new_timeline(self, length: int, marks, value: int):
        """The step slider with its marks (viser sets marks only when a slider is made, so a new
        pair gets a new slider), 0 = the scenes after the reset."""
        old = getattr(self, "timeline", None)
        if old is not None:
            old.remove()
        ends = ((0, "0"), (length, str(length)))
        with self._timeline_box:
            slider = self.server.gui.add_slider(
                "Step", min=0, max=length, step=1, initial_value=value, marks=(*ends, *marks), order=0.0
            )
        slider.on_update(lambda _: self.submit(self.draw))
        return slider

    def draw(self) -> None:
        if len(self.tracks) < 2:
            return
        step, solo = int(self.timeline.value), self.solo.value
        frames = {side: t.frames for side, t in self.tracks.items()}
        notes = {
            side: "scene not recorded (traces only)" for side, t in self.tracks.items() if t.frames is None
        }
        self.scene.show(frames, step, solo, notes)
        self.where.content = (
            "showing step "
            + str(step)
            + ": "
            + "; ".join(f"{side} {where_text(t, step)}" for side, t in self.tracks.items())
        )
        self.plots.update(self.tracks["A"], self.tracks["B"], step, self.first_diff, solo)
