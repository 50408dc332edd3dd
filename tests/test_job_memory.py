"""What a worker sends back besides the result (`sct_core.evaluation.jobs.episode_delta`): since v
is computed on demand, a success's memory delta draws its features after the episode, so a failure
there must end that episode as an error (never the run), and a run that keeps no memory
(`--frozen-memory`, or a row whose modules read none) must not compute it at all."""

from __future__ import annotations

import dataclasses

from sct_core.episode_memory import ALL_PARTS, NO_PARTS, MemoryParts
from sct_core.evaluation.jobs import EpisodeJob, episode_delta, setup_error
from sct_core.memory import ExperienceMemory
from sct_core.stack import RunSpec


class Episode:
    def __init__(self, delta=None, error: Exception | None = None):
        self.delta, self.error, self.calls = delta, error, 0

    def memory_delta(self, parts: MemoryParts) -> ExperienceMemory:
        self.calls += 1
        self.parts = parts
        if self.error is not None:
            raise self.error
        return self.delta


def _result(outcome: str):
    job = EpisodeJob(row="all", index=0, spec=RunSpec(), task_id=0, init_state=0, seed=0)
    return dataclasses.replace(setup_error(job, ""), outcome=outcome, error="")


def test_a_failing_memory_delta_makes_that_episode_an_error():
    episode = Episode(error=ValueError("policy.features(obs) returned non-finite values"))
    result, delta = episode_delta(episode, _result("success"), ALL_PARTS)
    assert result.outcome == "error"
    assert result.error.startswith("memory: ValueError: policy.features(obs) returned non-finite values")
    assert delta.tasks() == []


def test_a_success_sends_its_delta_and_a_failure_or_a_frozen_run_computes_none():
    full = ExperienceMemory()
    episode = Episode(delta=full)
    images_only = MemoryParts(pairs=False, images=True)
    assert episode_delta(episode, _result("success"), images_only)[1] is full
    assert episode.calls == 1 and episode.parts == images_only  # the parts reach the episode
    for outcome, parts in (("failure", ALL_PARTS), ("success", NO_PARTS)):
        episode = Episode(error=AssertionError("must not be called"))
        result, delta = episode_delta(episode, _result(outcome), parts)
        assert episode.calls == 0 and result.outcome == outcome and delta.tasks() == []
