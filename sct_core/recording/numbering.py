"""How a recording numbers steps for people: the app's numbering (`app/events.py`), one for the
event log, the summary and the recording's own text.

Steps shown to people count from 1: "step 24" is the 24th control step, `StepRecord.step` 23,
logged at index 23 of the `step` timeline (which, like `StepRecord.step`, counts from 0). A
self-stopped episode ends at the step whose action the stop withheld, one after its executed
steps: `EpisodeResult.steps` 61, stop issued at step 62.
"""

from __future__ import annotations


def page_step(timeline_step: int) -> int:
    """The step number people read for a row at `timeline_step` (= `StepRecord.step`)."""
    return int(timeline_step) + 1


def end_step(outcome: dict) -> int:
    """The step an episode ended at, from its outcome record (an `EpisodeResult` as a dict)."""
    return int(outcome["steps"]) + (1 if outcome["self_stopped"] else 0)


def outcome_words(outcome: dict) -> str:
    """`failure self-stopped at step 62 (61 actions executed; the stop step's is withheld): ...`,
    `success at step 55`: the outcome in the words of the app's last log line."""
    end = f"at step {end_step(outcome)}"
    if outcome["self_stopped"]:
        end = f"self-stopped {end}" + (", before the goal held" if outcome["early_stop"] else "")
        end += f" ({outcome['steps']} actions executed; the stop step's is withheld)"
    error = f": {outcome['error']}" if outcome.get("error") else ""
    return f"{outcome['outcome']} {end}{error}"
