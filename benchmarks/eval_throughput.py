"""Evaluation throughput with 1 and 2 workers (local process pool and Ray), side by side in one run.

    .venv/bin/python benchmarks/eval_throughput.py [--episodes-per-task 4] [--tasks 0,1]

Each configuration runs the same `vla-sct eval` job (full VLA-SCT row, first-success protocol, no
recording) into a fresh folder and is timed end to end, including worker start-up. It also checks
that every configuration produced identical episode results. Target: >= 1.7x with 2 workers.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from sct_core.process_env import configure_process


def run(argv: list[str], out: Path) -> tuple[float, dict]:
    from sct_core.evaluation.commands import eval_main
    from sct_core.evaluation.results import ResultsStore

    t0 = time.perf_counter()
    if eval_main([*argv, "--out", str(out)]) != 0:
        raise RuntimeError(f"eval failed: {argv}")
    wall = time.perf_counter() - t0
    eps = {
        e["episode_id"]: (e["outcome"], e["steps"], e["perturbed_steps"])
        for e in ResultsStore(out).read_episodes()
    }
    return wall, eps


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported; the workers inherit it
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="spatial")
    ap.add_argument("--tasks", default="0,1")
    ap.add_argument("--episodes-per-task", type=int, default=4)
    ap.add_argument("--backends", default="local,ray")
    args = ap.parse_args()
    base = ["--suite", args.suite, "--tasks", *args.tasks.split(","), "--modules", "all"]
    base += ["--episodes-per-task", str(args.episodes_per_task), "--record", "none", "--round-size", "4"]
    n = args.episodes_per_task * len(args.tasks.split(","))
    table = Table(
        title=f"eval throughput: {n} episodes ({args.suite}, tasks {args.tasks}), {os.cpu_count()} CPUs"
    )
    for c in ("backend", "workers", "wall s", "episodes / min", "speed-up vs 1 worker", "same results"):
        table.add_column(c, justify="right")
    with tempfile.TemporaryDirectory() as tmp:
        for backend in args.backends.split(","):
            ref_wall, ref = None, None
            for workers in (1, 2):
                argv = [*base, "--backend", backend, "--workers", str(workers)]
                wall, eps = run(argv, Path(tmp) / f"{backend}-{workers}")
                if ref is None:
                    ref_wall, ref = wall, eps
                table.add_row(
                    backend,
                    str(workers),
                    f"{wall:.1f}",
                    f"{60 * n / wall:.1f}",
                    f"{ref_wall / wall:.2f}x",
                    "yes" if eps == ref else "NO",
                )
    Console(width=140).print(table)


if __name__ == "__main__":
    main()
