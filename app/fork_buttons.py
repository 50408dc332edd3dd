"""The branch buttons (on the timeline and in the SCT knobs tab): fork *after* the timeline's step k
(steps 1..k kept, the branch decides k+1 on) or *before* it (steps 1..k-1 kept, the branch decides
step k itself again: what a user means by "change what happened at k"), each with the current
knobs or with every SCT module off; a line under them says which steps each keeps."""

from __future__ import annotations

from typing import Protocol

import viser

AFTER = ("Fork after", "Without SCT after")
BEFORE = ("Fork before", "Without SCT before")


class ForkControls(Protocol):
    def request_fork(self, bare: bool, before: bool = False) -> None: ...


def fork_words(step: int, steps: int, finished: bool = False) -> str:
    """What the buttons do at the timeline's page step `step` of a run of `steps` records
    (`finished`: the run has ended; its last step then has nothing after it)."""
    if steps == 0 or step == 0:
        return "_at step 0 (the reset): **after** branches from the reset; **before**: nothing to re-decide_"
    ended = finished and step >= steps
    kept_after = "the run has ended here" if ended else f"keeps steps 1-{step}, runs on from {step + 1}"
    kept_before = f"keeps steps 1-{step - 1}" if step > 1 else "keeps no step"
    return (
        f"_at step {step}: **after** {kept_after}; **before** {kept_before} and decides step {step} "
        "again with the knobs as set now_"
    )


class ForkButtons:
    def __init__(self, server: viser.ViserServer, controls: ForkControls):
        gui = server.gui
        self.after = gui.add_button_group("Branch after step", AFTER)
        self.before = gui.add_button_group("Branch before step", BEFORE)
        self.words = gui.add_markdown(fork_words(0, 0))
        self.note = gui.add_markdown(" ", visible=False)
        self.after.on_click(lambda event: controls.request_fork(event.target.value.startswith("Without")))
        self.before.on_click(
            lambda event: controls.request_fork(event.target.value.startswith("Without"), before=True)
        )

    def show_at(self, step: int, steps: int, finished: bool = False) -> None:
        self.words.content = fork_words(step, steps, finished)

    def show_state(self, reason: str) -> None:
        """Hide the buttons and say why (viser's button groups cannot be disabled)."""
        for widget in (self.after, self.before, self.words):
            widget.visible = not reason
        self.note.visible = bool(reason)
        self.note.content = f"_forks are off: {reason}_" if reason else " "
