"""What the SCT modules are to the controller: three Protocols and the step context they read.

Every control step `SCTController.step` builds one `StepContext` and calls, in this order:

1. `Gate.update(ctx)` (module A+B on): open the perturbation window or not, from `ctx.scores`;
2. while `Gate.is_open`: `Perturber.perturb(ctx, rng)` (the executed action) and then
   `Gate.after_action(ctx)` (close the window when it is done);
3. `Terminator.decide(ctx)` (module C on): the stop and its diagnostics.

Events go to `ctx.event(...)`. `ctx.feature` (v) is computed when a module first reads it, so a
module that does not read it costs no camera frame. Modules are built with no arguments and read
their settings from `ctx.config` at every call, so a config change applies from the next step.
What an episode changes lives in the attributes named by `Module.STATE` (immutable values),
which `get_state`/`set_state` copy for forks (`SCTController.get_state`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from sct_core.events import EventKind, StepEvent
from sct_core.features import LazyFeature

if TYPE_CHECKING:
    from sct_core.config import SCTConfig
    from sct_core.envs.base import ActionSpec, Observation
    from sct_core.memory import ExperienceMemory
    from sct_core.records import LWMEDiagnostics, TerminationDiagnostics
    from sct_core.trajectory import TrajectoryScores


@dataclass(frozen=True)
class StepContext:
    """One control step as the modules see it (read-only; `events` collects what they report)."""

    t: int  # the step being decided (the step record's `step`)
    config: SCTConfig
    task: str  # the task key (the memory's)
    obs: Observation  # what the policy acted on
    action: np.ndarray  # (7,) the policy's action, validated
    closing: bool  # the gripper is commanded closed (action[6] > 0)
    lazy_feature: LazyFeature  # v of `obs` on demand (read `feature`); an array is taken as it is
    memory: ExperienceMemory  # the memory this module reads
    spec: ActionSpec
    scores: TrajectoryScores | None  # the latest trajectory evaluation (None: window not full)
    new_scores: bool  # `scores` were computed at this step
    events: list[StepEvent]

    def __post_init__(self) -> None:
        if not isinstance(self.lazy_feature, LazyFeature):
            object.__setattr__(self, "lazy_feature", LazyFeature.known(self.lazy_feature))

    @property
    def feature(self) -> np.ndarray:
        """The visual feature v of `obs`, computed on the first read at this step."""
        return self.lazy_feature.value

    def event(self, kind: EventKind, text: str, **data: object) -> None:
        self.events.append(StepEvent(kind, self.t, text, data))


@dataclass(frozen=True)
class Proposal:
    """A perturber's answer: the action to execute instead of the policy's (None: keep it) and the
    step record's diagnostics (None: nothing to show)."""

    action: np.ndarray | None
    lwme: LWMEDiagnostics | None = None


class Module:
    """Episode state by attribute name: subclasses set `STATE` and write those fields in `reset`."""

    STATE: tuple[str, ...] = ()

    def reset(self) -> None:
        """A new episode starts."""

    def get_state(self) -> dict:
        return {k: getattr(self, k) for k in self.STATE}

    def set_state(self, state: dict) -> None:
        for k in self.STATE:
            setattr(self, k, state[k])


class _Stateful(Protocol):
    def reset(self) -> None: ...

    def get_state(self) -> dict: ...

    def set_state(self, state: dict) -> None: ...


class Gate(_Stateful, Protocol):
    """Module A's decision: when the perturbation window is open."""

    is_open: bool

    def update(self, ctx: StepContext) -> None:
        """Before the action is chosen (module A+B on): open the window or not."""

    def after_action(self, ctx: StepContext) -> None:
        """After a step whose action was chosen with the window open: close it when done."""

    def close(self) -> None:
        """Module A+B was switched off: close now (the controller reports it)."""


class Perturber(_Stateful, Protocol):
    """Module B: the executed action while the gate is open."""

    def perturb(self, ctx: StepContext, rng: np.random.Generator) -> Proposal: ...


class Terminator(_Stateful, Protocol):
    """Module C: whether to stop at this step's observation."""

    def decide(self, ctx: StepContext) -> tuple[TerminationDiagnostics | None, bool]: ...
