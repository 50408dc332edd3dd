"""The visual feature vector v of paper Eq. 4 for policies that do not provide their own.

A VLA has a vision backbone whose pooled features are the natural v (OpenVLA's adapter exposes
`features(obs)`); the scripted stand-in has none. The default is a downsampled camera image,
standardised to zero mean and unit norm. Why this one:
- it is cheap (an area resize of one 224x224 image, ~0.1 ms), so it can run every control step;
- downsampling keeps the layout (where the arm and the objects are) and drops texture detail that
  should not change which memories are "the same situation";
- zero mean / unit norm removes global brightness and contrast (as the Pearson match of module C
  does) and fixes the scale of ||v_c - v_i||^2 to [0, 4] (= 2 (1 - r) with r the Pearson
  correlation), so one RBF gamma works for every image size (see `sct_core.config`).

v on demand (`LazyFeature`, `feature_of`): the controller hands the modules and the memory a
handle per step that computes v when first read. Most steps nobody reads it (modules none, a
failed episode), so their camera frame is never drawn; a frame read after the env has moved on is
drawn from its own state, pixel for pixel (`sct_core.envs.rendering.Frames`), so a late v is the
v of that step. A policy's own features are deferred only where the policy says which of them
are at hand now (`cached_features(obs)`: a value its model call left, which a later
`features(obs)` would recompute by another path); for any other policy v is computed at once.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from sct_core.envs.base import Observation
from sct_core.policies.base import FeatureExtractor


@dataclass(frozen=True)
class ImageFeatures:
    """`FeatureExtractor`: a `size` x `size` (grayscale or colour) standardised camera image."""

    camera: str = "agentview"
    size: int = 16
    grayscale: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 1:
            raise ValueError(f"size must be an integer >= 1, got {self.size!r}")

    @property
    def dim(self) -> int:
        return self.size * self.size * (1 if self.grayscale else 3)

    def check(self, obs: Observation) -> None:
        """Raise what `self(obs)` would for a missing camera, without drawing the frame."""
        if self.camera not in obs.images:
            raise ValueError(f"camera {self.camera!r} not in the observation (has {', '.join(obs.images)})")

    def at_hand(self, obs: Observation) -> np.ndarray | None:
        return None  # always deferrable: the frame is the same whenever it is drawn

    def __call__(self, obs: Observation) -> np.ndarray:
        self.check(obs)
        img = obs.images[self.camera]
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"image from {self.camera!r} must be HxWx3, got shape {img.shape}")
        if self.grayscale:
            img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        small = cv2.resize(img, (self.size, self.size), interpolation=cv2.INTER_AREA)
        v = small.astype(np.float32).ravel()
        v -= v.mean()
        norm = float(np.linalg.norm(v))
        # A uniform image has no layout to compare: return zeros (distance 1 to every unit vector).
        return v / norm if norm > 0 else v


class PolicyFeatures:
    """`FeatureExtractor` that prefers `policy.features(obs)` and otherwise uses `fallback`."""

    def __init__(self, policy: object, fallback: FeatureExtractor) -> None:
        own = getattr(policy, "features", None)
        self._own = own if callable(own) else None
        cached = getattr(policy, "cached_features", None)
        self._cached = cached if callable(cached) and self._own else None
        self._fallback = fallback
        self._dim = getattr(policy, "feature_dim", None) if self._own else fallback.dim

    @property
    def uses_policy(self) -> bool:
        return self._own is not None

    @property
    def dim(self) -> int:
        # A policy's feature size may only be known after its first call.
        return int(self._dim) if self._dim is not None else -1

    def at_hand(self, obs: Observation) -> np.ndarray | None:
        """v of `obs` if it must be taken now, else None (it may be computed later, the same)."""
        if self._own is None:
            return feature_at_hand(self._fallback, obs)
        if self._cached is None:
            return self(obs)  # a policy that does not say what it caches: v now, as it gives it
        v = self._cached(obs)
        return None if v is None else self._checked(v)

    def __call__(self, obs: Observation) -> np.ndarray:
        if self._own is None:
            return self._fallback(obs)
        return self._checked(self._own(obs))

    def _checked(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=np.float32).ravel()
        if not np.all(np.isfinite(v)):
            raise ValueError("policy.features(obs) returned non-finite values")
        self._dim = v.size
        return v


def features_for(policy: object, cfg) -> FeatureExtractor:
    """The feature extractor the controller should use for `policy` under an `SCTConfig`."""
    fallback = ImageFeatures(cfg.feature_camera, cfg.feature_size, cfg.feature_grayscale)
    return PolicyFeatures(policy, fallback)


def feature_at_hand(extract: FeatureExtractor, obs: Observation) -> np.ndarray | None:
    """`extract.at_hand(obs)`: v of `obs` where it must be taken now, None where it can wait; an
    extractor without `at_hand` (any callable) is computed now, as it always was."""
    at_hand = getattr(extract, "at_hand", None)
    if not callable(at_hand):
        return extract(obs)
    check = getattr(extract, "check", None)
    if callable(check):
        check(obs)  # a missing camera fails at its step, not when the memory is built
    return at_hand(obs)


class LazyFeature:
    """The feature v of one step's observation, computed by `extract(obs)` when `value` is first
    read and kept (then obs and extractor are let go). Copies share it; it pickles as its value
    (a worker never gets the extractor, i.e. the policy)."""

    __slots__ = ("_extract", "_obs", "_value")

    def __init__(self, extract: Callable[[Observation], np.ndarray] | None, obs, value=None) -> None:
        self._extract, self._obs = (None, None) if value is not None else (extract, obs)
        self._value = None if value is None else np.asarray(value, dtype=np.float32)

    @classmethod
    def known(cls, value) -> LazyFeature:
        return cls(None, None, value)

    @property
    def computed(self) -> bool:
        return self._value is not None

    @property
    def value(self) -> np.ndarray:
        if self._value is None:
            self._value = np.asarray(self._extract(self._obs), dtype=np.float32)
            self._extract = self._obs = None
        return self._value

    def __reduce__(self):
        return LazyFeature.known, (self.value,)

    def __copy__(self) -> LazyFeature:
        return self

    def __deepcopy__(self, memo) -> LazyFeature:
        return self  # immutable once computed, and the same value whenever it is

    def __repr__(self) -> str:
        return f"LazyFeature({'computed' if self.computed else 'pending'})"


def feature_of(extract: FeatureExtractor, obs: Observation) -> LazyFeature:
    """v of `obs` on demand: taken now where the extractor says it must be (`feature_at_hand`),
    else computed on the first read."""
    return LazyFeature(extract, obs, feature_at_hand(extract, obs))
