"""`vla-sct app --from DIR`: the episodes of a `vla-sct eval` output folder, listed with a filter
and a sort; any of them opened as recorded (its recorded states replayed: exactly as it ran, on any
machine) or re-simulated in the live scene from its recorded settings, seed and round memory
(`sct_core.evaluation.evaluated_episodes`); the timeline and forks work on both. At the end of a
re-simulation the page says whether its outcome and step count match the record. Any two of them
(any rows, tasks, initial states) are marked as A and B and opened in the compare view
(`app.compare_link`)."""

from __future__ import annotations

import dataclasses
import html
from pathlib import Path
from typing import Protocol

import viser

from app.compare_link import CompareLink, link_html
from app.episode_labels import episode_label
from sct_core.episode_states import load_states
from sct_core.evaluation.evaluated_episodes import Replay, check, find_episode, list_episodes, run_spec
from sct_core.evaluation.results import ResultsStore
from sct_core.provenance import describe
from sct_core.records import EpisodeMeta, EpisodeResult, StepRecord

ALL = "(any)"  # not a row name: eval rows are named after their modules, e.g. "all"
SORTS = {
    "as evaluated": None,
    "outcome": lambda e: (e["outcome"], e["index"]),
    "steps (most first)": lambda e: (-int(e["steps"]), e["index"]),
    "task, init state": lambda e: (e["suite"], e["task_id"], e["init_state"], e["row"]),
}
MAX_TABLE_ROWS = 200  # a 500-episode run lists the first 200 of the filter (the dropdown has all)


def check_folder(folder: Path) -> None:
    """One-line `ValueError` unless `folder` is an eval output folder with evaluated episodes."""
    if not Path(folder).is_dir():
        raise ValueError(f"--from {folder}: no such folder")
    if not (Path(folder) / "episodes.jsonl").is_file():
        raise ValueError(f"--from {folder}: not a `vla-sct eval` output folder (no episodes.jsonl)")
    if not list_episodes(folder):
        raise ValueError(f"--from {folder}: no evaluated episodes in episodes.jsonl")


def check_first(folder: Path, episode_id: str | None, resimulate: bool) -> None:
    """One-line `ValueError` unless the episode to open first (`--episode`, default the first)
    exists and, to be shown as recorded, its states file is there and unchanged."""
    line = list_episodes(folder)[0] if episode_id is None else find_episode(folder, episode_id)
    if line.get("states") and not resimulate:
        load_states(Path(folder) / line["states"]["file"], line["states"]["sha256"])


def eval_settings(folder: Path, trust_remote_code: bool = False) -> dict:
    """The run fields of the folder's first evaluated episode (env, suite, policy, image size,
    render quality, step cap, protocol) and its choice (task, init state, seed), as
    `AppConfig.replace` keywords: the page's stack is then the one the episodes ran on. The trust
    in a checkpoint's code is the user's flag now, never the folder's."""
    line = list_episodes(folder)[0]
    spec = run_spec(folder, line)
    return {
        **{k: getattr(spec, k) for k in ("env", "suite", "image_size", "render_quality", "max_steps")},
        "policy": dataclasses.replace(spec.policy, trust_remote_code=trust_remote_code),
        "protocol": line["protocol"],
        "task": line["task_id"],
        "init_state": line["init_state"],
        "seed": line["seed"],
        "warmup_episodes": 0,  # the re-simulated episodes bring their own round's memory
    }


def stop_word(line: dict) -> str:
    if not line["self_stopped"]:
        return "no"
    return "early" if line.get("early_stop") else "yes"


def select(
    episodes: list[dict], outcome: str = ALL, row: str = ALL, sort: str = "as evaluated"
) -> list[dict]:
    """The episodes with that outcome and row (`ALL`: any), in the order `sort` names."""
    kept = [e for e in episodes if outcome in (ALL, e["outcome"]) and row in (ALL, e["row"])]
    key = SORTS[sort]
    return kept if key is None else sorted(kept, key=key)


def table_html(episodes: list[dict], total: int) -> str:
    cols = ("row", "task", "init", "seed", "outcome", "steps", "gate", "stop")
    head = "".join(f"<th style='text-align:left;padding-right:6px'>{c}</th>" for c in cols)
    body = []
    for e in episodes[:MAX_TABLE_ROWS]:
        cells = (
            e["row"],
            f"{e['suite']}/{e['task_id']}",
            e["init_state"],
            e["seed"],
            e["outcome"],
            e["steps"],
            "opened" if e["gate_activated"] else "closed",
            stop_word(e),
        )
        body.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>")
    note = f"{len(episodes)} of {total} episodes" + (
        f" (first {MAX_TABLE_ROWS} listed)" if len(episodes) > MAX_TABLE_ROWS else ""
    )
    return (
        f"<div style='font-size:0.75em;padding:0 1em 0 0.75em;max-height:16em;overflow-y:auto'>{note}"
        f"<table style='border-collapse:collapse'><tr>{head}</tr>{''.join(body)}</table></div>"
    )


def match_text(replay: Replay) -> str:
    """ "matches the record: ..." or "differs: recorded X, re-simulated Y" (after `check`)."""
    got, want = replay.episode.result, replay.recorded
    if replay.matches:
        return f"matches the record: {got.outcome} after {got.steps} steps"
    error = f" ({got.error})" if got.error else ""
    return (
        f"differs: recorded {want['outcome']} after {want['steps']} steps, "
        f"re-simulated {got.outcome} after {got.steps}{error}"
    )


def opened_text(line: dict) -> str:
    return (
        f"re-simulating {line['row']} #{line['index']} (`{line['episode_id']}`), recorded "
        f"{line['outcome']} after {line['steps']} steps: press Play"
    )


class ReplayReport(Protocol):
    def show_replay(self, text: str) -> None: ...


class ReplayCheck:
    """An `EpisodeObserver` of a re-simulated episode: at its end, `check` it against the record
    and report "matches the record" / "differs: ..." (`replay` is set once `prepare` returned)."""

    def __init__(self, report: ReplayReport):
        self.report = report
        self.replay: Replay | None = None

    def on_episode_start(self, meta: EpisodeMeta) -> None:
        self.report.show_replay(opened_text(self.replay.recorded) if self.replay else "re-simulating")

    def on_step(self, record: StepRecord) -> None:
        pass

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.report.show_replay(match_text(check(self.replay)))


class RecordNote:
    """An `EpisodeObserver` of a replayed record: says on the page that it shows recorded states."""

    def __init__(self, report: ReplayReport, line: dict):
        self.report, self.line = report, line

    def on_episode_start(self, meta: EpisodeMeta) -> None:
        line = self.line
        self.report.show_replay(
            f"replaying {line['row']} #{line['index']} (`{line['episode_id']}`) from its recorded "
            "states (exactly as it ran, on any machine; a fork re-simulates up to its step): press Play"
        )

    def on_step(self, record: StepRecord) -> None:
        pass

    def on_episode_end(self, result: EpisodeResult) -> None:
        self.report.show_replay(f"replayed the record: {result.outcome} after {result.steps} steps")


class EvaluatedControls(Protocol):
    def request_open_evaluated(self, folder: Path, episode_id: str, row: str, resimulate: bool) -> None: ...
    def request_redraw(self, draw) -> None: ...


def pair_text(a: dict | None, b: dict | None) -> str:
    """The pair marked for the compare view."""
    names = (html.escape(episode_label(x)) if x else "(none: pick one, press as A / as B)" for x in (a, b))
    return "\n\n".join(f"**{side}**: {name}" for side, name in zip("AB", names, strict=True))


class EvaluatedPanel:
    """The folder's episodes: filter by outcome and row, sort, pick one and **Open** it; mark any
    two as A and B and **Compare** them."""

    def __init__(self, server: viser.ViserServer, controls: EvaluatedControls, folder: Path):
        gui = server.gui
        self.folder = Path(folder)
        self.episodes = list_episodes(self.folder)
        outcomes = sorted({e["outcome"] for e in self.episodes})
        rows = list(dict.fromkeys(e["row"] for e in self.episodes))
        gui.add_markdown(f"**{len(self.episodes)} evaluated episodes** in `{self.folder}`")
        host = describe(ResultsStore(self.folder).provenance())
        self.host = gui.add_markdown(f"<small>ran on {html.escape(host)}</small>")
        self.outcome = gui.add_dropdown("Outcome", (ALL, *outcomes), initial_value=ALL)
        self.row = gui.add_dropdown("Row", (ALL, *rows), initial_value=ALL)
        self.sort = gui.add_dropdown("Sort", tuple(SORTS), initial_value="as evaluated")
        self.choice = gui.add_dropdown("Episode", ("(none)",))
        self.open = gui.add_button(
            "Open (as recorded)", hint="replay its recorded states: exactly as it ran, on any machine"
        )
        self.resimulate = gui.add_button(
            "Re-simulate", hint="run it again from its settings, seed and memory (exact only on its CPU)"
        )
        self.status = gui.add_markdown(" ")
        # any two episodes, each picked under its own filter: the chosen one is marked A or B
        self.mark = gui.add_button_group(
            "Compare", ("as A", "as B"), hint="mark the chosen episode as A or B of a comparison"
        )
        self.pair = {"A": self.episodes[0], "B": self.episodes[min(1, len(self.episodes) - 1)]}
        self.pair_view = gui.add_markdown(pair_text(self.pair["A"], self.pair["B"]))
        self.compare = gui.add_button(
            "Compare A and B",
            hint="both side by side on one timeline (a page of its own), at their first difference",
        )
        self.compare_view = gui.add_html(" ")
        self.link = CompareLink(self.folder, server.get_host())
        self.table = gui.add_html(" ")
        self._shown: dict[str, dict] = {}
        for widget in (self.outcome, self.row, self.sort):
            widget.on_update(lambda _: controls.request_redraw(self.refresh))
        self.open.on_click(lambda _: self._open(controls, resimulate=False))
        self.resimulate.on_click(lambda _: self._open(controls, resimulate=True))
        self.mark.on_click(lambda event: self._mark(controls, event.target.value))
        self.compare.on_click(lambda _: controls.request_redraw(self.open_compare))
        self.refresh()

    def refresh(self) -> None:
        shown = select(self.episodes, self.outcome.value, self.row.value, self.sort.value)
        self._shown = {episode_label(e): e for e in shown}
        self.choice.options = tuple(self._shown) or ("(none)",)
        self.table.content = table_html(shown, len(self.episodes))

    def _open(self, controls: EvaluatedControls, resimulate: bool) -> None:
        line = self._shown.get(self.choice.value)
        if line is not None:
            controls.request_open_evaluated(self.folder, line["episode_id"], line["row"], resimulate)

    def _mark(self, controls: EvaluatedControls, which: str) -> None:
        line = self._shown.get(self.choice.value)
        if line is not None:
            controls.request_redraw(lambda: self.set_pair(which[-1], line))

    def set_pair(self, side: str, line: dict) -> None:
        """Mark `line` as episode `side` ("A" or "B") of the comparison (on the loop thread)."""
        self.pair[side] = line
        self.pair_view.content = pair_text(self.pair["A"], self.pair["B"])

    def open_compare(self) -> str | None:
        """Open the marked pair in the compare view (on the loop thread); its page's URL, or None
        (and one line on the tab) when the folder cannot be read any more."""
        a, b = self.pair["A"], self.pair["B"]
        self.compare_view.content = "<small>opening the compare view…</small>"
        try:
            url = self.link.open(a, b)
        except (ValueError, OSError) as exc:  # e.g. the folder was moved since the page opened
            self.compare_view.content = (
                f"<small>cannot open the compare view: {html.escape(str(exc))}</small>"
            )
            return None
        self.compare_view.content = link_html(url, self.link.port)
        return url

    def close(self) -> None:
        self.link.close()

    def show_status(self, text: str) -> None:
        self.status.content = text
