"""The `Policy` and `FeatureExtractor` protocols (the seams real VLAs plug into)."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from sct_core.envs.base import Observation, SnapshotUnsupported, TaskSpec

__all__ = ["FeatureExtractor", "Policy", "SnapshotUnsupported"]


@runtime_checkable
class Policy(Protocol):
    name: str

    def reset(self, task: TaskSpec, seed: int) -> None: ...

    def act(self, obs: Observation) -> np.ndarray:
        """Return a 7-D action (see `sct_core.envs.base`)."""
        ...

    def get_state(self) -> object:
        """What shapes the policy's next actions (plan, RNG, queued action chunk), for forking an
        episode; raises `SnapshotUnsupported` (saying why) when it cannot be captured."""
        ...

    def set_state(self, state: object) -> None:
        """Continue from a `get_state()` result."""
        ...


@runtime_checkable
class FeatureExtractor(Protocol):
    """Maps an observation to the visual feature vector v used by the RBF weights (paper Eq. 4)."""

    dim: int

    def __call__(self, obs: Observation) -> np.ndarray: ...
