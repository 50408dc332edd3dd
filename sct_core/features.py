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
"""

from __future__ import annotations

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

    def __call__(self, obs: Observation) -> np.ndarray:
        if self.camera not in obs.images:
            raise ValueError(f"camera {self.camera!r} not in the observation (has {', '.join(obs.images)})")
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
        self._fallback = fallback
        self._dim = getattr(policy, "feature_dim", None) if self._own else fallback.dim

    @property
    def uses_policy(self) -> bool:
        return self._own is not None

    @property
    def dim(self) -> int:
        # A policy's feature size may only be known after its first call.
        return int(self._dim) if self._dim is not None else -1

    def __call__(self, obs: Observation) -> np.ndarray:
        if self._own is None:
            return self._fallback(obs)
        v = np.asarray(self._own(obs), dtype=np.float32).ravel()
        if not np.all(np.isfinite(v)):
            raise ValueError("policy.features(obs) returned non-finite values")
        self._dim = v.size
        return v


def features_for(policy: object, cfg) -> FeatureExtractor:
    """The feature extractor the controller should use for `policy` under an `SCTConfig`."""
    fallback = ImageFeatures(cfg.feature_camera, cfg.feature_size, cfg.feature_grayscale)
    return PolicyFeatures(policy, fallback)
