"""Alternative termination scores to the paper's whole-frame Pearson, for study (issue #14); the
controller still uses `sct_core.termination` only.

The measured failure of whole-frame Pearson: the static scene dominates the correlation, so a
frame one step before the goal holds scores as high as a success frame. Two attacks:

- `ContrastiveScore`: also remember near-success frames (the last k frames before the goal first
  held in the memory's successful episodes) as negatives; the score is the best success match
  minus the best negative match, S_pos - S_neg in [-1, 1] (stop when it exceeds a margin).
- `MaskedScore`: Pearson over the task-relevant pixels only: those where the task's success
  images differ most from its reset views (the part of the scene the task changes), a fraction
  `keep` of the image.

All work on preprocessed image vectors (`sct_core.termination.Preprocess`) and score many
frames at once: (M, n) frames -> (M,) scores.

A third attack changes the stop rule, not the score: `persistent` asks S_max > tau for k
consecutive steps, so the one near-success frame that scores like success no longer stops.
"""

from __future__ import annotations

import numpy as np


def standardize_rows(x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """Rows of x (M, n), restricted to `mask` (n,) if given, minus their mean and scaled to unit
    norm, as float32; constant rows become zeros (r = 0 against anything)."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2:
        raise ValueError(f"x must be (M, n), got {x.shape}")
    if mask is not None:
        x = x[:, np.asarray(mask, dtype=bool)]
    c = x - x.mean(axis=1, keepdims=True)
    norm = np.linalg.norm(c, axis=1, keepdims=True)
    return np.where(norm > 0, c / np.where(norm > 0, norm, 1.0), 0.0).astype(np.float32)


def best_similarity(frames: np.ndarray, bank: np.ndarray) -> np.ndarray:
    """(M,) max over the standardised `bank` rows (N, n) of S = (r + 1)/2 for standardised frames."""
    if len(bank) == 0:
        return np.full(len(frames), np.nan)
    r = np.clip(frames @ bank.T, -1.0, 1.0).max(axis=1)
    return (r.astype(np.float64) + 1.0) / 2.0


class PearsonScore:
    """The paper's score: best whole-frame S against the success images."""

    def __init__(self, positives: np.ndarray) -> None:
        self.positives = standardize_rows(positives)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        return best_similarity(standardize_rows(frames), self.positives)


class ContrastiveScore:
    """S_pos - S_neg: the best success match minus the best near-success (negative) match."""

    def __init__(self, positives: np.ndarray, negatives: np.ndarray, mask: np.ndarray | None = None) -> None:
        self.mask = mask
        self.positives = standardize_rows(positives, mask)
        self.negatives = standardize_rows(negatives, mask)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        x = standardize_rows(frames, self.mask)
        neg = best_similarity(x, self.negatives)
        return best_similarity(x, self.positives) - np.nan_to_num(neg, nan=0.0)


def change_mask(positives: np.ndarray, resets: np.ndarray, keep: float = 0.2) -> np.ndarray:
    """(n,) bool: the `keep` fraction of pixels where the mean success image differs most from
    the mean reset view (ties broken by index)."""
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must be in (0, 1], got {keep}")
    diff = np.abs(np.mean(positives, axis=0, dtype=np.float64) - np.mean(resets, axis=0, dtype=np.float64))
    k = max(2, int(round(keep * diff.size)))
    mask = np.zeros(diff.size, dtype=bool)
    mask[np.argsort(-diff, kind="stable")[:k]] = True
    return mask


class MaskedScore:
    """Best S against the success images over the task-relevant pixels (`change_mask`)."""

    def __init__(self, positives: np.ndarray, mask: np.ndarray) -> None:
        self.mask = np.asarray(mask, dtype=bool)
        self.positives = standardize_rows(positives, self.mask)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        return best_similarity(standardize_rows(frames, self.mask), self.positives)


def persistent(s_max: np.ndarray, k: int) -> np.ndarray:
    """(E, T) the lowest S over the last k steps (t-k+1 .. t) of each row of s_max (E, T); NaN
    where the window reaches before step 0 or holds a NaN. `persistent(s, k) > tau` is the stop
    rule "S_max > tau for k consecutive steps" (k = 1: the paper's rule)."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    s = np.asarray(s_max, dtype=np.float64)
    out = s.copy()
    for j in range(1, k):
        shifted = np.full_like(s, np.nan)
        shifted[:, j:] = s[:, :-j]
        out = np.minimum(out, shifted)  # NaN propagates: an unscored step breaks the run
    return out
