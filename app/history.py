"""The running history of one episode, accumulated from its `StepRecord`s for plots and paths."""

from __future__ import annotations

import numpy as np

from sct_core.records import StepRecord

ACTION_NAMES = ("dx", "dy", "dz", "drx", "dry", "drz", "gripper")
SCORE_NAMES = ("efficiency", "stability", "smoothness", "quality")


class History:
    """Per-step series; a missing value (no scores yet, module C off) is NaN so plots show a gap."""

    def __init__(self) -> None:
        self.steps: list[int] = []
        self.eef: list[np.ndarray] = []
        self.bare: list[np.ndarray] = []
        self.perturbed: list[bool] = []
        self.scores: list[tuple[float, ...]] = []
        self.quality_threshold: list[float] = []
        self.termination: list[float] = []
        self.tau: list[float] = []
        self.original: list[np.ndarray] = []
        self.final: list[np.ndarray] = []
        self.gate_open_step: int | None = None  # 0-based record step
        self.gate_open_pos: np.ndarray | None = None
        self.scored_step: int | None = None  # 0-based record step the scores first appeared

    @classmethod
    def of(cls, records) -> History:
        """The history of these records (e.g. the first k of a run, for the timeline)."""
        h = cls()
        for record in records:
            h.add(record)
        return h

    def __len__(self) -> int:
        return len(self.steps)

    def add(self, record: StepRecord) -> None:
        self.steps.append(record.step)
        self.eef.append(np.asarray(record.eef_pos, dtype=float))
        self.bare.append(np.asarray(record.bare_eef_pos, dtype=float))
        self.perturbed.append(bool(record.perturbed))
        s = record.scores
        if s is not None and self.scored_step is None:
            self.scored_step = record.step
        self.scores.append(tuple(float(getattr(s, n)) for n in SCORE_NAMES) if s else (np.nan,) * 4)
        self.quality_threshold.append(float(record.quality_threshold))
        term = record.termination
        self.termination.append(float(term.best_score) if term else np.nan)
        self.tau.append(float(term.threshold) if term else np.nan)
        self.original.append(np.asarray(record.original_action, dtype=float))
        self.final.append(np.asarray(record.final_action, dtype=float))
        if record.gate_open and self.gate_open_step is None:
            self.gate_open_step = record.step
            self.gate_open_pos = self.eef[-1]

    def path(self) -> np.ndarray:
        return np.array(self.eef).reshape(-1, 3)

    def bare_path(self) -> np.ndarray:
        return np.array(self.bare).reshape(-1, 3)

    def score_series(self) -> dict[str, np.ndarray]:
        """Name -> (N,) series for the scores plot, the thresholds included."""
        scores = np.array(self.scores, dtype=float).reshape(-1, 4)
        series = {name: scores[:, i] for i, name in enumerate(SCORE_NAMES)}
        series["quality threshold"] = np.array(self.quality_threshold)
        series["termination S_max"] = np.array(self.termination)
        series["tau"] = np.array(self.tau)
        return series

    def action_series(self, dim: int) -> tuple[np.ndarray, np.ndarray]:
        """Original and final action along one dimension, each (N,)."""
        if not 0 <= dim < len(ACTION_NAMES):
            raise ValueError(f"dim must be in [0, {len(ACTION_NAMES)}), got {dim}")
        original = np.array(self.original).reshape(-1, len(ACTION_NAMES))
        final = np.array(self.final).reshape(-1, len(ACTION_NAMES))
        return original[:, dim], final[:, dim]
