"""`vla-sct app --from DIR` (an evaluated episode replayed from its recorded states or
re-simulated in the live page) and the tau "would
stop here" marker, against a real `vla-sct eval` folder on the embedded benchmark and a real
`viser.ViserServer(port=0)` (no browser)."""

from __future__ import annotations

import math
import os
from types import SimpleNamespace

import numpy as np
import pytest

from app.from_eval import ALL, check_folder, episode_label, match_text, select
from app.main import AppConfig, main, serve
from sct_core.evaluation.commands import eval_main
from sct_core.evaluation.evaluated_episodes import list_episodes
from sct_core.evaluation.trace_reader import load_traces
from sct_core.provenance import cpu_model


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("evalrun") / "out"
    argv = [
        "--suite", "spatial", "--tasks", "0", "--episodes-per-task", "2", "--warmup-episodes", "2",
        "--modules", "all", "--image-size", "64", "--max-steps", "150", "--record", "none",
        "--out", str(out),
    ]  # fmt: skip
    assert eval_main(argv) == 0
    return out


@pytest.fixture(scope="module")
def app(folder, tmp_path_factory):
    """The app on the folder; the first evaluated episode is opened, re-simulated, at the start."""
    memory = tmp_path_factory.mktemp("mem") / "memory.npz"
    cfg = AppConfig().replace(from_dir=folder, tune_from=folder, port=0, memory=memory, record="none")
    with serve(cfg) as (session, _url):
        yield session


def expected_stop(records, tau: float, min_steps: int, persistence: int = 1) -> int | None:
    """The controller's stop rule, step by step: the page step of the stop, or None."""
    above = 0
    for t, r in enumerate(records):
        s = r.termination.best_score if r.termination is not None else math.nan
        above = above + 1 if s > tau else 0
        if above >= persistence and t >= min_steps:
            return t + 1
    return None


@pytest.mark.parametrize("button", ["open", "resimulate"])
def test_an_evaluated_episode_is_shown_live_as_recorded(app, folder, button):
    session, episodes = app, list_episodes(folder)
    page = session.view.page
    assert [e["row"] for e in episodes] == ["all", "all"]
    assert "2 of 2 episodes" in page.evaluated.table.content
    assert f"ran on {cpu_model()}, {os.cpu_count()} cores" in page.evaluated.host.content
    for line in episodes:  # as a user does: pick it in the list, press Open or Re-simulate
        page.evaluated.choice.value = episode_label(line)
        getattr(page.evaluated, button).value = True
        session.wait_idle()
        opened = "replaying" if button == "open" else "re-simulating"
        assert page.evaluated.status.content.startswith(opened)
        assert page.knobs.sliders["tau"].value == line["config"]["tau"]  # the row's recorded knobs
        assert f"memory round {line['round']} of row all" in page.memory.summary.content
        assert session.episode.episode_id == line["episode_id"] and not session.view.records
        result = session.run_to_end()
        assert (result.outcome, result.steps) == (line["outcome"], line["steps"])
        if button == "open":
            want = f"replayed the record: {line['outcome']} after {line['steps']} steps"
        else:
            want = f"matches the record: {line['outcome']} after {line['steps']} steps"
        assert page.evaluated.status.content == want and want in page.timeline.log.content
        # stepped through the normal view: the timeline has every step
        assert len(session.view.records) == line["steps"] + (1 if line["self_stopped"] else 0)
        assert session.config.module_ab and session.config.module_c  # the row's knobs ("all")


@pytest.mark.parametrize("resimulate", [False, True])
def test_an_evaluated_episode_forks_like_a_live_run(app, folder, resimulate):
    session = app
    line = list_episodes(folder)[1]
    session.open_evaluated(folder, line["episode_id"], line["row"], resimulate=resimulate)
    first = session.run_to_end()
    path = np.stack([r.eef_pos for r in session.view.records])
    session.fork(20)
    fork = session.run_to_end()
    assert (fork.outcome, fork.steps) == (first.outcome, first.steps)
    np.testing.assert_array_equal(np.stack([r.eef_pos for r in session.view.records]), path)


def test_the_list_filters_and_sorts(app, folder):
    panel, episodes = app.view.page.evaluated, list_episodes(folder)
    panel.outcome.value = episodes[0]["outcome"]
    n = sum(e["outcome"] == episodes[0]["outcome"] for e in episodes)
    assert len(panel.choice.options) == n and f"{n} of 2 episodes" in panel.table.content
    panel.outcome.value = ALL
    # a dropdown with a repeated option blanks the whole page in the browser (Mantine): the row
    # "all" must not meet the filter's "any"
    for dropdown in (panel.outcome, panel.row, panel.sort, panel.choice):
        assert len(set(dropdown.options)) == len(dropdown.options)
    outcome = episodes[0]["outcome"]
    assert all(e["outcome"] == outcome for e in select(episodes, outcome=outcome))
    assert select(episodes, row="nope") == []
    steps = [e["steps"] for e in select(episodes, sort="steps (most first)")]
    assert steps == sorted(steps, reverse=True)


def test_a_folder_that_is_not_an_eval_output_is_refused_in_one_line(tmp_path, capsys):
    with pytest.raises(ValueError, match="not a `vla-sct eval` output folder"):
        check_folder(tmp_path)
    assert main(["--from", str(tmp_path)], "vla-sct app") == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no episodes.jsonl" in err
    with pytest.raises(ValueError, match="no such folder"):
        check_folder(tmp_path / "typo")


def test_the_tau_slider_moves_the_would_stop_marker_without_a_re_run(app, folder):
    session = app
    line = list_episodes(folder)[0]
    session.open_evaluated(folder, line["episode_id"], line["row"])
    session.run_to_end()
    records = list(session.view.records)
    s = np.array([r.termination.best_score for r in records])
    assert np.isfinite(s).all()  # module C scores every step (the warm-up gave success images)
    page = session.view.page
    page.knobs.sliders["min_steps_before_stop"].value = 5  # the slider, as on the page
    for tau in (float(np.nanmax(s[5:])) - 0.002, float(np.median(s[5:])), 0.999):
        page.knobs.sliders["tau"].value = round(tau, 3)
        assert session.config.tau == round(tau, 3)
        want = expected_stop(records, round(tau, 3), 5)
        text = page.would_stop.content
        assert f"with tau {round(tau, 3):.3f} and min steps 5" in text
        assert want is not None or tau == 0.999  # the first value stops: just below the highest S_max
        if want is None:
            assert "would not stop in its" in text
        else:
            assert f"would stop at step {want} (" in text
            data = page.plots.scores.data
            marker = data[-1]  # the "would stop" series: a vertical line at that step
            assert set(data[0][np.isfinite(marker)]) == {float(want)}
    assert session.view.records == records  # nothing was re-run
    page.knobs.sliders["stop_persistence"].value = 3
    tau = round(float(np.median(s[5:])), 3)
    page.knobs.sliders["tau"].value = tau
    want = expected_stop(records, tau, 5, 3)
    assert (f"would stop at step {want} (" if want else "would not stop") in page.would_stop.content
    page.knobs.sliders["stop_persistence"].value = 1


def batch_early_stops(folder, tau: float, min_steps: int) -> tuple[int, int]:
    """(early stops, episodes with a known outcome) over the folder's traces, episode by episode."""
    traces = load_traces(folder)
    early = known = 0
    for a, b in zip(traces.starts[:-1], traces.starts[1:], strict=True):
        s, goal = traces.columns["s_max"][a:b], traces.columns["goal_holds"][a:b]
        stop = next((t for t in range(min_steps, b - a) if s[t] > tau), None)
        if stop is None and traces.columns["stop"][b - 1]:
            continue  # censored: the recorded run stopped before this value would
        known += 1
        early += stop is not None and not (stop > 0 and goal[stop - 1])
    return early, known


def test_the_tune_tab_marks_the_slider_on_the_batch_curves(app, folder):
    session, tab, knobs = app, app.view.page.tune, app.view.page.knobs
    knobs.sliders["min_steps_before_stop"].value = 5
    for tau in (0.6, 0.95, 0.999):
        knobs.sliders["tau"].value = tau
        early, known = batch_early_stops(folder, tau, 5)
        assert known == 2
        assert (
            f"at tau {tau:.3f} (min steps 5) over {known} episodes: early stops {100 * early / known:.1f} %"
            in (tab.text.content)
        )
        x, marker = tab.plot.data[0], tab.plot.data[-1]
        assert set(x[np.isfinite(marker)]) == {tau} and session.config.tau == tau
    knobs.sliders["min_steps_before_stop"].value = 20


def test_an_episode_that_cannot_be_rebuilt_leaves_the_page_as_it_was(app, folder):
    session, line = app, list_episodes(folder)[0]
    before = (session.episode, session.view.run_label, session.replay_of)
    rounds, aside = folder / "memory" / "all-rounds.json", folder / "rounds.kept"
    rounds.rename(aside)
    try:
        with pytest.raises(ValueError, match="no memory note for round"):
            session.open_evaluated(folder, line["episode_id"], line["row"])
    finally:
        aside.rename(rounds)
    assert (session.episode, session.view.run_label, session.replay_of) == before


def test_a_difference_from_the_record_is_said_with_both_outcomes():
    result = SimpleNamespace(outcome="failure", steps=150, error="")
    replay = SimpleNamespace(
        episode=SimpleNamespace(result=result), recorded={"outcome": "success", "steps": 57}
    )
    replay.matches = False
    assert match_text(replay) == "differs: recorded success after 57 steps, re-simulated failure after 150"
