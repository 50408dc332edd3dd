"""GUI controls: episode choice and transport, SCT knobs from `sct_core.config.TUNABLES`, module
toggles, memory and recording. Panels only translate widget events into `Controls` calls."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import viser

from app.events import PAUSE_KINDS, LogLine, render_log
from app.fork_buttons import ForkButtons
from app.images import thumbnails
from app.knob_widgets import BoundKnobs
from sct_core.config import TUNABLES, SCTConfig

PROTOCOLS = ("first-success", "self-stop")


class Controls(Protocol):
    """What the panels ask of the session (`app.requests.Requests` implements it)."""

    def play(self) -> None: ...
    def pause(self) -> None: ...
    def request_step(self) -> None: ...
    def request_reset(self) -> None: ...
    def request_rerun(self) -> None: ...
    def set_speed(self, steps_per_s: float) -> None: ...
    def request_choice(self, **changes) -> None: ...
    def set_param(self, path: str, value: object) -> None: ...
    def request_warm_up(self) -> None: ...
    def request_clear_memory(self) -> None: ...
    def request_reload_memory(self) -> None: ...
    def request_scrub(self, step: int) -> None: ...
    def set_pause_on(self, kind: str, on: bool) -> None: ...
    def request_fork(self, bare: bool, before: bool = False) -> None: ...
    def set_saliency(self, on: bool, dim: int) -> None: ...
    def request_redraw(self, draw: Callable[[], None]) -> None: ...


# About what the Task dropdown shows on one line of the "large" panel; longer labels are cut there.
LABEL_CHARS = 36


@dataclass(frozen=True)
class TaskOption:
    task_id: int
    label: str  # what the dropdown shows
    instruction: str  # in full, under the dropdown


def task_options(tasks) -> list[TaskOption]:
    """Dropdown labels for `Env.tasks()`: "<id>: " and the words of the task's instruction that
    tell it from the suite's other tasks, cut to `LABEL_CHARS` ("3: … on the cookie box …" for
    "pick up the black bowl on the cookie box and place it on the plate"). Unique through the id."""
    tasks = list(tasks)
    labels = short_labels([t.task_id for t in tasks], [t.instruction for t in tasks])
    return [TaskOption(t.task_id, label, t.instruction) for t, label in zip(tasks, labels, strict=True)]


def short_labels(ids: list[int], texts: list[str]) -> list[str]:
    """`task_options`' labels: "<id>: " (never cut) and the distinctive words, cut to fit.
    Tasks whose cut words still read the same ("put both the alphabet soup and…" twice in
    libero_10) are labelled again among themselves, by what they do not share."""
    prefixes = [f"{i}: " for i in ids]
    cuts = [
        short_label(words, LABEL_CHARS - len(prefix))
        for prefix, words in zip(prefixes, distinctive_words(texts), strict=True)
    ]
    labels = [prefix + cut for prefix, cut in zip(prefixes, cuts, strict=True)]
    same: dict[str, list[int]] = {}
    for k, cut in enumerate(cuts):
        same.setdefault(cut, []).append(k)
    for group in same.values():
        if 1 < len(group) < len(texts):  # a smaller set each time: the recursion ends
            again = short_labels([ids[k] for k in group], [texts[k] for k in group])
            for k, label in zip(group, again, strict=True):
                labels[k] = label
    return labels


def distinctive_words(texts: list[str]) -> list[str]:
    """Each text without the words all of them start and end with ("…" in their place); every
    text keeps at least one word, and a single text is kept whole."""
    words = [t.split() for t in texts]
    if len(words) < 2 or not all(words):
        return list(texts)
    keep = min(map(len, words)) - 1  # words that may go, leaving each text one
    head = 0
    while head < keep and len({w[head] for w in words}) == 1:
        head += 1
    tail = 0
    while head + tail < keep and len({w[-1 - tail] for w in words}) == 1:
        tail += 1
    return [" ".join(["…"] * (head > 0) + w[head : len(w) - tail] + ["…"] * (tail > 0)) for w in words]


def short_label(text: str, limit: int = LABEL_CHARS) -> str:
    """`text` cut to at most `limit` characters, "…" marking the cut: at a word boundary, or
    inside its first word (after a leading "…") when that alone is too long."""
    if len(text) <= limit:
        return text
    room = text[: limit - 1]
    cut = room.rsplit(" ", 1)[0]  # all of `room` when it has no space
    if cut == "…":  # a leading "…" and a word too long to fit: cut inside the word
        cut = room
    return cut.removesuffix(" …") + "…"


def instruction_markdown(instruction: str) -> str:
    """The task's instruction as wrapping text (markdown's special characters escaped)."""
    escaped = "".join(f"\\{c}" if c in "\\`*_[]<>#|~" else c for c in instruction)
    return f"_{escaped}_"


class EpisodePanel:
    """Suite / task / initial state / seed / protocol, and play, pause, step, reset, re-run, speed."""

    def __init__(self, server: viser.ViserServer, controls: Controls, suites: tuple[str, ...], suite: str):
        gui = server.gui
        self._controls = controls
        self._options: list[TaskOption] = []
        self.suite = gui.add_dropdown("Suite", suites, initial_value=suite)
        self.task = gui.add_dropdown("Task", ("(loading)",))
        # the dropdown cuts long instructions (LIBERO's): the chosen one in full, wrapping
        self.instruction = gui.add_markdown(" ")
        self.init_state = gui.add_slider("Initial state", min=0, max=49, step=1, initial_value=0)
        self.seed = gui.add_number("Seed", 0, min=0, step=1)
        self.protocol = gui.add_dropdown("Protocol", PROTOCOLS, initial_value=PROTOCOLS[0])
        self.transport = gui.add_button_group("Run", ("Play", "Pause", "Step", "Reset"))
        self.rerun = gui.add_button(
            "Re-run with these settings", icon=viser.Icon.REFRESH, hint="same initial state and seed"
        )
        self.speed = gui.add_slider(
            "Target speed (steps/s, 0 = max)", min=0, max=60, step=1, initial_value=20
        )
        self.busy = gui.add_markdown(" ")
        self.busy_bar = gui.add_progress_bar(0.0, animated=True, visible=False)
        self.pause_on = {
            kind: gui.add_checkbox(f"Pause when {what}", False, hint="stop playing at that step")
            for kind, what in PAUSE_KINDS.items()
        }
        for kind, box in self.pause_on.items():
            box.on_update(lambda _, k=kind, b=box: controls.set_pause_on(k, bool(b.value)))
        self._muted = False  # True while the session writes the widgets (no feedback loop)

        self.suite.on_update(lambda _: self._changed(suite=self.suite.value))
        self.task.on_update(lambda _: self._task_changed())
        self.init_state.on_update(lambda _: self._changed(init_state=int(self.init_state.value)))
        self.seed.on_update(lambda _: self._changed(seed=int(self.seed.value)))
        self.protocol.on_update(lambda _: self._changed(protocol=self.protocol.value))
        self.transport.on_click(lambda event: self._transport(event.target.value))
        self.rerun.on_click(lambda _: controls.request_rerun())
        self.speed.on_update(lambda _: controls.set_speed(float(self.speed.value)))

    def show_busy(self, text: str | None, percent: float = 0.0) -> None:
        """While the worker is busy (warm-up): say so, show progress, and switch off Play / Step /
        Reset / Re-run so a press cannot queue silently behind it (viser's button groups cannot
        be disabled: the group is hidden meanwhile)."""
        busy = text is not None
        self.busy.content = f"**{text}**" if busy else " "
        self.busy_bar.visible = busy
        self.busy_bar.value = percent
        self.transport.visible = not busy
        self.rerun.disabled = busy

    def _transport(self, which: str) -> None:
        action = {
            "Play": self._controls.play,
            "Pause": self._controls.pause,
            "Step": self._controls.request_step,
            "Reset": self._controls.request_reset,
        }[which]
        action()

    def _option(self) -> TaskOption:
        for option in self._options:
            if option.label == self.task.value:
                return option
        raise ValueError(f"unknown task {self.task.value!r}")

    def _task_changed(self) -> None:
        self._changed(task_id=self._option().task_id)  # the session's show_choice writes the instruction

    def _changed(self, **changes) -> None:
        if not self._muted:
            self._controls.request_choice(**changes)

    def show_choice(
        self, tasks, task_id: int, init_state: int, num_init_states: int, seed: int, protocol: str, suite: str
    ) -> None:
        """Reflect the session's episode choice without triggering callbacks back into it."""
        self._muted = True
        try:
            self._options = task_options(tasks)
            self.task.options = tuple(o.label for o in self._options)
            option = next(o for o in self._options if o.task_id == task_id)
            self.task.value = option.label
            self.instruction.content = instruction_markdown(option.instruction)
            self.init_state.max = max(1, num_init_states - 1)
            self.init_state.value = init_state
            self.seed.value = seed
            self.protocol.value = protocol
            self.suite.value = suite
        finally:
            self._muted = False


class KnobsPanel:
    """One slider per tunable SCT knob and a checkbox per module; changes apply from the next step.
    `bound` holds every knob widget of the page (this tab's and the Tune tab's τ)."""

    def __init__(self, server: viser.ViserServer, controls: Controls, cfg: SCTConfig):
        gui = server.gui
        self.rerun = gui.add_button(
            "Re-run with these knobs", icon=viser.Icon.REFRESH, hint="same initial state and seed"
        )
        self.rerun.on_click(lambda _: controls.request_rerun())
        self.forks = ForkButtons(server, controls)
        self.bound = BoundKnobs(controls.set_param)
        self.module_ab = self.bound.checkbox(
            gui,
            cfg,
            "module_ab",
            "A+B: evaluate + perturb",
            "trajectory evaluation gate and grasp perturbation",
        )
        self.module_c = self.bound.checkbox(
            gui, cfg, "module_c", "C: termination", "stop when the view matches a success memory"
        )
        self.sliders = {t.path: self.bound.slider(gui, cfg, t.path) for t in TUNABLES.values()}

    def show_values(self, cfg: SCTConfig) -> None:
        """Set every knob widget of the page to `cfg` (the session's knobs), not sent back."""
        self.bound.show(cfg)


class MemoryPanel:
    """Memory summary, warm-up progress, and warm-up / clear / reload buttons."""

    def __init__(self, server: viser.ViserServer, controls: Controls):
        gui = server.gui
        self.summary = gui.add_markdown("memory: not loaded")
        self.thumbs = gui.add_image(
            np.full((56, 56, 3), 225, np.uint8), label="success images", format="jpeg", visible=False
        )
        self.progress = gui.add_progress_bar(0.0, animated=False, visible=False)
        self.buttons = gui.add_button_group("Memory", ("Warm up", "Clear", "Reload"))
        actions = {
            "Warm up": controls.request_warm_up,
            "Clear": controls.request_clear_memory,
            "Reload": controls.request_reload_memory,
        }
        self.buttons.on_click(lambda event: actions[event.target.value]())

    def show(self, text: str, images: np.ndarray | None = None) -> None:
        self.summary.content = text
        strip = thumbnails(images) if images is not None else None
        self.thumbs.visible = strip is not None
        if strip is not None:
            self.thumbs.image = strip
            self.thumbs.label = f"success images ({len(images)}; up to 8 shown)"

    def show_progress(self, done: int, total: int, text: str) -> None:
        self.progress.visible = done < total
        self.progress.value = 100.0 * done / max(1, total)
        self.summary.content = text


class RecordingPanel:
    def __init__(self, server: viser.ViserServer):
        self.text = server.gui.add_markdown("recording: none yet")

    def show(self, path: str | None, mode: str) -> None:
        if mode == "none":
            self.text.content = "Recording is off (`--record none`)."
        elif path is None:
            self.text.content = "No recording yet."
        else:
            note = " (kept only if the episode fails)" if mode == "failures" else ""
            self.text.content = (
                f"Rerun file{note}:\n\n{wrap_path(path)}\n\nReplay: {wrap_path(f'vla-sct replay {path}')}"
            )


def wrap_path(text: str) -> str:
    """Code that wraps anywhere (a long path must not run out of the narrow panel)."""
    escaped = text.replace("&", "&amp;").replace("<", "&lt;")
    return f'<code style="overflow-wrap:anywhere;white-space:pre-wrap">{escaped}</code>'


class TimelinePanel:
    """The current run's timeline (page steps; 0 = the reset frame), a jump-to-event list and the
    event log, newest first. Input goes to `Controls.request_scrub`; `AppView` writes the rest."""

    NONE = "(jump to an event)"

    def __init__(self, server: viser.ViserServer, controls: Controls):
        gui = server.gui
        self.slider = gui.add_slider(
            "Timeline",
            min=0,
            max=1,
            step=1,
            initial_value=0,
            disabled=True,
            hint="scrub the current run (from its records; the simulation is not touched)",
        )
        self.jump = gui.add_dropdown("Go to event", (self.NONE,))
        self.forks = ForkButtons(server, controls)
        self.log = gui.add_html(render_log([]))
        self._targets: dict[str, int] = {}
        self._muted = False
        self.slider.on_update(lambda _: self._muted or controls.request_scrub(int(self.slider.value)))

        def jump(_) -> None:
            if not self._muted and self.jump.value in self._targets:
                controls.request_scrub(self._targets[self.jump.value])

        self.jump.on_update(jump)

    def show(self, steps: int, at: int, finished: bool = False) -> None:
        self._muted = True
        try:
            if self.slider.max != max(1, steps):
                self.slider.max = max(1, steps)
            self.slider.disabled = steps == 0
            if self.slider.value != at:
                self.slider.value = at
        finally:
            self._muted = False
        self.forks.show_at(at, steps, finished)

    def show_log(self, lines: list[LogLine], cursor: int | None = None) -> None:
        self.log.content = render_log(lines, cursor)
        targets: dict[str, int] = {}
        for line in reversed(lines):
            if line.step:
                label, n = line.label(), 2
                while label in targets:
                    label, n = f"{line.label()} ({n})", n + 1
                targets[label] = line.step
        if list(targets) != list(self._targets):
            self._muted = True
            try:
                self._targets = targets
                self.jump.options = (self.NONE, *targets)
                self.jump.value = self.NONE
            finally:
                self._muted = False
