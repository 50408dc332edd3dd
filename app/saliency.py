"""The saliency toggle: which pixels drove the chosen action dimension of a local torch policy
(the tiny VLA, a local OpenVLA), drawn over the camera tile.

The maps come from `sct_core.policies.saliency` (gradient x input on the observation the policy
acted on); the session computes them on its worker thread after a step (every single step when
paused) and `AppView` draws the result. While playing, at most once per `interval_s` and, since a
map is a forward and a backward pass of the model (several steps' worth of the loop's time on a
loaded 2-core host), at most `BUDGET` of the wall time: after a map that took c seconds the next
is due c / BUDGET seconds after it began (issue 26 point 13: Saliency on kept >= 10 steps/s).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

import numpy as np
import viser

from sct_core.envs.base import ACTION_NAMES, Observation

GUI_INTERVAL_S = 0.1  # the gauges' pace: one map per redraw at most
BUDGET = 1 / 3  # the share of the wall time maps may take while playing


def unsupported(policy: object) -> str | None:
    """Why `policy` has no saliency (None when it has: an in-process torch model on the OpenVLA path)."""
    if callable(getattr(policy, "observation_inputs", None)) and getattr(policy, "model", None) is not None:
        return None
    name = getattr(policy, "name", type(policy).__name__)
    return f"saliency needs a local torch policy (--policy tinyvla or openvla); {name!r} is not one"


class SaliencyOverlay:
    """Toggle state and pace; `compute` returns the overlaid camera frame or None."""

    def __init__(
        self,
        interval_s: float = GUI_INTERVAL_S,
        clock: Callable[[], float] = time.perf_counter,
        budget: float = BUDGET,
    ):
        if not 0 < budget <= 1:
            raise ValueError(f"budget must be in (0, 1], got {budget}")
        self.on = False
        self.dim = 0
        self.interval_s = interval_s
        self.clock = clock
        self.budget = budget
        self._due = -math.inf  # when the next map may be computed while playing

    def compute(self, policy, obs: Observation, camera: str, force: bool = False) -> np.ndarray | None:
        """The `camera` frame of `obs` with the map of action dimension `dim` over it; None when
        off, not due yet (unless `force`), or the camera is not in the observation."""
        from sct_core.policies.saliency import action_saliency, overlay

        now = self.clock()
        if not self.on or obs is None or camera not in obs.images:
            return None
        if not force and now < self._due:
            return None
        maps = action_saliency(policy, obs, self.dim)
        self._due = now + max(self.interval_s, (self.clock() - now) / self.budget)
        heat = maps.get(camera, next(iter(maps.values())))
        return overlay(obs.images[camera], heat)


def saliency_controls(server: viser.ViserServer, controls) -> tuple:
    """The checkbox and the action-dimension dropdown (Episode tab)."""
    gui = server.gui
    box = gui.add_checkbox("Saliency", False, hint="which camera pixels drove the chosen action dimension")
    dim = gui.add_dropdown("Saliency of", ACTION_NAMES, initial_value=ACTION_NAMES[0])
    box.on_update(lambda _: controls.set_saliency(bool(box.value), ACTION_NAMES.index(dim.value)))
    dim.on_update(lambda _: controls.set_saliency(bool(box.value), ACTION_NAMES.index(dim.value)))
    return box, dim
