"""What an episode adds to the experience memory when it succeeds (rule in `sct_core.runner`'s
docstring): the (feature, executed action) of each executed step up to the first step where the
goal held (or, with `memory_scope="grasp"`, up to where the gripper had closed and held), and the
termination camera's frame at that first goal step.

The trail keeps each step's feature as the controller's handle (`sct_core.features.LazyFeature`):
v is computed in `delta()`, for the stored steps of a successful episode only, from the frames of
the states they were in (drawn pixel for pixel when read late). Call `delta()` before the env
leaves the episode's scene (is closed, or on LIBERO loads another task): older frames not drawn
by then cannot be."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from sct_core.features import LazyFeature
from sct_core.memory import ExperienceMemory

if TYPE_CHECKING:
    from sct_core.config import SCTConfig


@dataclass(frozen=True)
class MemoryParts:
    """Which parts of a success's memory entries are kept: the (v, action) pairs module B's
    perturber reads and the success image module C's terminator reads. Keeping only what a run's
    modules read changes no outcome and saves the late-drawn v of every stored step (a frame and a
    feature each) where B is off."""

    pairs: bool = True
    images: bool = True

    @classmethod
    def read_by(cls, config: SCTConfig) -> MemoryParts:
        """The parts the modules `config` switches on read: B the pairs, C the
        images (the gates read no memory)."""
        return cls(pairs=bool(config.module_ab), images=bool(config.module_c))


ALL_PARTS, NO_PARTS = MemoryParts(), MemoryParts(pairs=False, images=False)


@dataclass
class MemoryTrail:
    features: list[LazyFeature] = field(default_factory=list)
    acts: list[np.ndarray] = field(default_factory=list)
    closing: int = 0  # consecutive close-commanded executed steps
    grasp_end: int | None = None  # executed steps before the gripper had closed and held
    first_goal: int | None = None  # index of the first executed step after which the goal held
    success_image: np.ndarray | None = None

    def add(self, feature, action, gripper_command: float, goal: bool, image, hold_steps: int) -> None:
        """One executed step: its feature (a `LazyFeature`, or an array), its action (stored
        float32), the policy's gripper command (> 0: close), whether the goal holds after it, and
        the frame `image()` gives."""
        self.features.append(feature if isinstance(feature, LazyFeature) else LazyFeature.known(feature))
        self.acts.append(np.asarray(action, dtype=np.float32))
        self.closing = self.closing + 1 if gripper_command > 0 else 0
        if self.grasp_end is None and self.closing >= hold_steps:
            self.grasp_end = len(self.acts)
        if goal and self.first_goal is None:
            self.first_goal = len(self.acts) - 1
            self.success_image = image().copy()

    @property
    def feats(self) -> list[np.ndarray]:
        """Every executed step's v (computed now where it was not yet)."""
        return [f.value for f in self.features]

    def stored_steps(self, succeeded: bool, memory_scope: str) -> int:
        """How many of the first executed steps `delta` stores (0 unless the episode succeeded)."""
        if not succeeded or self.first_goal is None:
            return 0
        end = self.first_goal + 1
        if memory_scope == "grasp" and self.grasp_end is not None:
            end = min(end, self.grasp_end)
        return end

    def delta(
        self, key: str, succeeded: bool, memory_scope: str, parts: MemoryParts = ALL_PARTS
    ) -> ExperienceMemory:
        """The memory entries for task `key` (empty unless the episode succeeded), of `parts`."""
        delta = ExperienceMemory()
        if not succeeded or self.first_goal is None:
            return delta
        end = self.stored_steps(succeeded, memory_scope)
        if end > 0 and parts.pairs:
            feats = [f.value for f in self.features[:end]]
            delta.extend(key, np.stack(feats), np.stack(self.acts[:end]))
        if parts.images:
            delta.add_images(key, self.success_image)
        return delta

    def copy(self) -> MemoryTrail:
        """A copy that can grow apart from this one (the arrays themselves are never changed; the
        feature handles are shared: each is one step's v, whoever computes it)."""
        return replace(self, features=list(self.features), acts=list(self.acts))
