"""The saliency overlay's pace while playing (`app.saliency.SaliencyOverlay`): at most one map per
`interval_s`, and maps take at most `budget` of the wall time, by a clock that the map itself
advances (no real time)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

import sct_core.policies.saliency as saliency_maps
from app.saliency import SaliencyOverlay


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def overlay_with(monkeypatch):
    """An overlay on a fake clock whose maps take `cost` seconds of it."""

    def make(cost: float) -> tuple[SaliencyOverlay, Clock, list]:
        clock, made = Clock(), []

        def slow_map(policy, obs, dim):
            made.append(clock.now)
            clock.now += cost
            return {"agentview": np.ones((4, 4))}

        monkeypatch.setattr(saliency_maps, "action_saliency", slow_map)
        overlay = SaliencyOverlay(interval_s=0.1, clock=clock, budget=1 / 3)
        overlay.on = True
        return overlay, clock, made

    return make


OBS = SimpleNamespace(images={"agentview": np.zeros((8, 8, 3), np.uint8)})


def play(overlay: SaliencyOverlay, clock: Clock, until: float, step_s: float) -> None:
    """Steps of `step_s` each (plus what the maps take), a map asked for after each."""
    while clock.now < until:
        clock.now += step_s
        overlay.compute(None, OBS, "agentview")


def test_cheap_maps_come_at_most_once_per_interval(overlay_with):
    overlay, clock, made = overlay_with(cost=0.001)
    play(overlay, clock, until=1.0, step_s=0.01)
    assert all(b - a >= 0.1 for a, b in zip(made, made[1:], strict=False))
    assert 9 <= len(made) <= 10  # the interval, not the budget, sets the pace


def test_costly_maps_take_at_most_the_budget_of_the_wall_time(overlay_with):
    overlay, clock, made = overlay_with(cost=0.2)  # a map costs 4 steps of 50 ms
    play(overlay, clock, until=6.0, step_s=0.05)
    assert len(made) * 0.2 <= clock.now / 3 + 0.2
    assert all(b - a >= 0.6 for a, b in zip(made, made[1:], strict=False))  # 0.2 s / (1/3)


def test_a_forced_map_is_made_at_once(overlay_with):
    overlay, clock, made = overlay_with(cost=0.2)
    assert overlay.compute(None, OBS, "agentview") is not None
    assert overlay.compute(None, OBS, "agentview") is None  # not due while playing
    assert overlay.compute(None, OBS, "agentview", force=True) is not None  # a single step, a toggle
    assert len(made) == 2


def test_the_budget_is_a_share_of_the_time():
    with pytest.raises(ValueError, match="budget"):
        SaliencyOverlay(budget=0)
