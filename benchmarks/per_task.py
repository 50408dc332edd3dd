"""Success per task of each row of a result folder, with 95 % Wilson intervals (Markdown).

    .venv/bin/python benchmarks/per_task.py docs/results/tinyvla-libero_spatial-heldout-n10
    .venv/bin/python benchmarks/per_task.py DIR --rows none all

Reads the folder's episodes (`episodes.jsonl.gz` of a result folder, or `episodes.jsonl` of an eval
output folder); warm-up and error episodes are not counted (an error is neither a success nor a
failure of the policy), and their number is printed under the table.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path


def read_episodes(folder: Path) -> list[dict]:
    """A result folder's episodes (`vla-sct report`'s reader), or an eval output folder's, the last
    line per episode (a resumed run writes an episode again when it re-runs it)."""
    from sct_core.evaluation.report import read_episodes as read_result_episodes
    from sct_core.evaluation.results import ResultsStore
    from sct_core.evaluation.rounds import latest_per_episode

    if (folder / "episodes.jsonl.gz").exists():
        return read_result_episodes(folder)
    if (folder / "episodes.jsonl").exists():
        return latest_per_episode(ResultsStore(folder).read_episodes())
    raise SystemExit(f"per_task: {folder} has no episodes.jsonl(.gz)")


def per_task_table(episodes: list[dict], rows: list[str] | None = None) -> str:
    from sct_core.evaluation.tables import wilson_interval

    counts: dict[tuple[str, str, int], list[int]] = defaultdict(list)
    errors = 0
    for e in episodes:
        if e["row"] == "warmup":  # the memory's seed episodes, not an evaluated row
            continue
        if e["outcome"] == "error":
            errors += 1
            continue
        counts[(e["row"], e["suite"], int(e["task_id"]))].append(int(e["outcome"] == "success"))
    names = rows or list(dict.fromkeys(r for r, _, _ in counts))  # the run's own row order
    keys = sorted({(s, t) for _, s, t in counts})

    def cell(xs: list[int]) -> str:
        if not xs:
            return "-"
        lo, hi = wilson_interval(sum(xs), len(xs))
        return f"{sum(xs)}/{len(xs)} [{100 * lo:.0f}, {100 * hi:.0f}]"

    lines = ["| suite | task | " + " | ".join(names) + " |", "|---|---:|" + "---|" * len(names)]
    for suite, task in keys:
        lines.append(
            f"| {suite} | {task} | " + " | ".join(cell(counts[(r, suite, task)]) for r in names) + " |"
        )
    totals = [sum((counts[(r, s, t)] for s, t in keys), []) for r in names]
    lines.append("| all | | " + " | ".join(cell(xs) for xs in totals) + " |")
    lines.append(f"\nsuccess k/n [95 % Wilson interval, %]; error episodes left out: {errors}")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--rows", nargs="*", help="rows to show (default: all, in the run's order)")
    args = ap.parse_args()
    print(per_task_table(read_episodes(args.folder), args.rows))


if __name__ == "__main__":
    main()
