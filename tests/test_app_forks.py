"""Fork after step k and fork before step k (issue 26 defect 6) through the app's buttons, on the
real embedded benchmark, scripted policy and SCT controller, against a real
`viser.ViserServer(port=0)` (no browser)."""

from __future__ import annotations

import numpy as np
import pytest

from app.fork_buttons import fork_words
from app.main import AppConfig, serve
from sct_core.stack import RunSpec


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("forks")
    run = RunSpec(memory=tmp / "memory.npz", record="none", warmup_episodes=2)
    with serve(AppConfig(run=run, port=0)) as (session, _):
        session.warm_up(2)
        yield session


def gate_step(records) -> int:
    """The page step at which the gate first opened."""
    return next(r.step for r in records if r.gate_open) + 1


def rerun_and_scrub_with_gate_threshold_0(session, k: int) -> None:
    """The run again to its end, the timeline at step k, a quality threshold every quality passes."""
    session.start_episode()
    session.run_to_end()
    session.view.page.timeline.slider.value = k
    session.wait_idle()
    session.set_param("quality_threshold", 0.0)


def press(session, group: str, button: str) -> None:
    """Click a fork button (it forks, then plays) and pause (the branch may have run a step)."""
    getattr(session.view.page.timeline.forks, group).value = button
    session.wait_idle()
    session.pause()


def test_fork_before_step_k_decides_step_k_again_and_after_keeps_it(app):
    session, page = app, app.view.page
    session.start_episode()
    parent = session.run_to_end()
    records = list(session.episode.records)
    k = gate_step(records)  # the gate opened at page step k
    assert records[k - 1].gate_open and not records[k - 2].gate_open

    # before step k with the knobs unchanged: step k is decided again, the same way
    page.timeline.slider.value = k
    session.wait_idle()
    assert f"at step {k}:" in page.timeline.forks.words.content
    press(session, "before", "Fork before")
    assert session.episode.fork_step == k - 1
    assert f"before step {k}, re-deciding it" in session.view.run_label
    again = session.run_to_end()
    assert (again.outcome, again.steps) == (parent.outcome, parent.steps)
    np.testing.assert_array_equal(session.episode.records[k - 1].final_action, records[k - 1].final_action)

    # before step k with a quality threshold the step's quality passes: the gate stays closed at k
    rerun_and_scrub_with_gate_threshold_0(session, k)
    press(session, "before", "Fork before")
    if len(session.episode.records) < k:
        session.step()
    fork = session.episode.records
    assert session.episode.fork_step == k - 1 and not fork[k - 1].gate_open  # step k, re-decided
    for a, b in zip(fork[: k - 1], records[: k - 1], strict=True):  # the steps before are the parent's
        np.testing.assert_array_equal(a.final_action, b.final_action)

    # after step k: step k is kept as it was (gate open), the branch starts at k + 1
    session.set_param("quality_threshold", 0.75)
    rerun_and_scrub_with_gate_threshold_0(session, k)
    press(session, "after", "Without SCT after")
    assert session.episode.fork_step == k and session.episode.records[k - 1].gate_open
    assert f"after step {k}, modules none" in session.view.run_label
    assert "fork of run" in page.previous.content
    session.set_param("quality_threshold", 0.75)


def test_the_buttons_say_what_each_fork_keeps():
    assert fork_words(30, 60) == (
        "_at step 30: **after** keeps steps 1-30, runs on from 31; **before** keeps steps 1-29 and "
        "decides step 30 again with the knobs as set now_"
    )
    assert "the run has ended here" in fork_words(60, 60, finished=True)
    # the latest step of a run that goes on (paused, or playing): a fork after it runs on
    assert "**after** keeps steps 1-3, runs on from 4" in fork_words(3, 3, finished=False)
    assert "nothing to re-decide" in fork_words(0, 60)


def test_fork_after_the_end_or_before_the_reset_says_why_and_keeps_the_run(app):
    session = app
    session.start_episode()
    session.run_to_end()
    episode = session.episode
    session.requests.request_fork(bare=False)  # after the last step of a finished run
    session.wait_idle()
    assert session.episode is episode and "nothing comes after it" in session.view.page.outcome.content
    session.requests.request_scrub(0)
    session.requests.request_fork(bare=False, before=True)
    session.wait_idle()
    assert session.episode is episode and "no step before it" in session.view.page.outcome.content
