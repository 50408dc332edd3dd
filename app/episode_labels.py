"""The one name of an evaluated episode that every list of them shows (the `--from` page's
dropdown, the compare view's pickers, the pair marked for a comparison): row, index, where it ran,
its outcome and its episode id, so two rows that ran the same task never share a name."""

from __future__ import annotations


def episode_label(line: dict) -> str:
    """The dropdown's name of an evaluated episode (unique: row and episode id)."""
    return (
        f"{line['row']} #{line['index']}: {line['suite']}/{line['task_id']} init {line['init_state']}"
        f" · {line['outcome']} in {line['steps']} · {line['episode_id']}"
    )
