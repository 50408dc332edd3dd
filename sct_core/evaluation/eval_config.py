"""The flags of `vla-sct eval` and `vla-sct sweep` (one frozen config per command, checked at
construction); what they mean for the results is in `sct_core.evaluation.commands`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import tyro

from sct_core.stack import RunSpec


def _eval_run() -> RunSpec:
    return RunSpec(modules="ablation")


@dataclass(frozen=True)
class EvalConfig:
    """Batch evaluation of a policy with and without the SCT modules."""

    run: Annotated[RunSpec, tyro.conf.arg(name="")] = field(default_factory=_eval_run)
    tasks: tuple[int, ...] = ()
    """Task ids to evaluate (default: every task of the suite)."""
    episodes_per_task: int = 5
    """Initial states per task (states 0..N-1 in the task's stored order, as LIBERO's protocol)."""
    first_state: int = 0
    """First evaluated initial state (states first..first+N-1): a run on states disjoint from a
    later evaluation's, e.g. traces to tune tau on (--first-state 40)."""
    workers: int = 1
    """Parallel episode workers (results do not depend on it)."""
    backend: Literal["local", "ray"] = "local"
    """local: in-process (1 worker) or a process pool; ray: Ray tasks."""
    ray_address: str | None = None
    """Ray cluster address (default: start Ray locally with `workers` CPUs)."""
    out: Path = Path("results/eval")
    """Output folder: episodes.jsonl (resumable), summary.json, results.md."""
    save_memory: Path | None = None
    """Save the memory of the last row (e.g. the full VLA-SCT row) here at the end."""
    frozen_memory: bool = False
    """Do not learn from evaluation episodes (only the loaded memory, the demos and the warm-up)."""
    memory_demos: tuple[Path, ...] = ()
    """Demonstration datasets (`vla-sct collect` folders, or folders of them, e.g. one per suite)
    whose demos seed the memory, replayed in this run's env with its features (before the warm-up,
    after --memory); with --frozen-memory and --warmup-episodes 0 the rows use the demos alone."""
    round_size: int = 8
    """Episodes per round; the memory is merged between rounds (part of the result's definition)."""
    base_seed: int = 0
    """Base of the per-episode seeds."""
    controls: tuple[Literal["ab-alpha0", "ab-shuffled", "random-stop", "all"], ...] = ()
    """Control rows after the module rows (sct_core/evaluation/control_rows.py): ab-alpha0, ab-shuffled,
    random-stop (a second pass matched to row c's stop rate), or all."""
    keep_errors: bool = False
    """On resume, keep episodes that ended in error (default: run them again; errors are set-up
    failures, not results)."""
    fail_fast: int = 3
    """Stop the run when its first N episodes all end in error with the same message (0: never)."""
    counterfactual: bool = False
    """For every episode where the gate opened or the controller stopped, also run it on from that
    step with the modules off and count whether SCT helped, hurt or changed nothing."""

    def __post_init__(self) -> None:
        for name in ("episodes_per_task", "workers", "round_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.fail_fast < 0:
            raise ValueError(f"--fail-fast must be >= 0, got {self.fail_fast}")
        if self.first_state < 0:
            raise ValueError(f"--first-state must be >= 0, got {self.first_state}")

    def states(self) -> range:
        """The evaluated initial states of every task."""
        return range(self.first_state, self.first_state + self.episodes_per_task)


def _sweep_run() -> RunSpec:
    return RunSpec(modules="all")


@dataclass(frozen=True)
class SweepConfig(EvalConfig):
    """Sensitivity of the full VLA-SCT to one config field (paper Fig. 3)."""

    run: Annotated[RunSpec, tyro.conf.arg(name="")] = field(default_factory=_sweep_run)
    param: str = "quality_threshold"
    """Config field: a tunable name (quality_threshold, tau, alpha, ...) or a dotted path."""
    values: tuple[str, ...] = ("0.55", "0.65", "0.75", "0.85", "0.95")
    """Values, comma- or space-separated."""
    out: Path = Path("results/sweep")
