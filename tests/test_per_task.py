"""`benchmarks/per_task.py`: the per-task table of a result folder adds up to the rows its
summary.json holds (computed there by `sct_core.evaluation.tables.aggregate`, a separate path)."""

from __future__ import annotations

import importlib.util
import json
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FOLDER = ROOT / "docs" / "results" / "tinyvla-all-first-success-n10-tuned"


def _per_task():
    spec = importlib.util.spec_from_file_location("per_task", ROOT / "benchmarks" / "per_task.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_table_adds_up_to_the_summary_rows():
    per_task = _per_task()
    episodes = per_task.read_episodes(FOLDER)
    lines = per_task.per_task_table(episodes).splitlines()
    names = [c.strip() for c in lines[0].strip("|").split("|")][2:]
    totals: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for row in json.loads((FOLDER / "summary.json").read_text())["rows"]:
        if row["suite"] == "average":  # the summary's across-suites row
            continue
        totals[row["row"]][0] += row["successes"]
        totals[row["row"]][1] += row["n"]
    last = next(line for line in lines if line.startswith("| all |"))
    cells = [c.strip() for c in last.strip("|").split("|")][2:]
    assert names and set(names) == set(totals)
    for name, cell in zip(names, cells, strict=True):
        assert cell.split(" ")[0] == f"{totals[name][0]}/{totals[name][1]}", name
    assert len([line for line in lines if line.startswith("| spatial |")]) == 8  # the suite's 8 tasks
