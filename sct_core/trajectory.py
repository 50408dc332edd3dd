"""Trajectory Evaluation (paper Sec. 2.1, Eq. 1-3). Implementation pending (issue 2)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TrajectoryScores:
    efficiency: float
    stability: float
    smoothness: float
    quality: float
