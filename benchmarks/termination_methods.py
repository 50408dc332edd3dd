"""Compare termination scores on recorded traces and frames (issue #14): the paper's whole-frame
Pearson, a contrastive score with near-success negatives, a task-focused (change-masked) Pearson,
and both combined. Reads what `benchmarks/termination_study_collect.py` wrote.

    .venv/bin/python benchmarks/termination_methods.py --dir results/termination-study

Per method and suite: the AUROC of the score as a per-step detector of "the goal holds in this
frame" (95 % interval: bootstrap over episodes); then, with the threshold chosen on the "select"
half of the episodes (`sct_core.evaluation.tune.select_half`), the held-out half's early-stop
rate and implied self-stop success (95 % Wilson intervals):

- at equal recall: the threshold that half (`--recall`) of the select half's goal-holding steps
  exceed (each method then detects the same share of "done" frames);
- as `vla-sct tune` recommends: early stops <= 5 % on the select half, highest implied success.

The stop rule is `vla-sct tune`'s: first step t >= min_steps_before_stop whose score (of the
frame after step t-1) exceeds the threshold.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import dataclasses  # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import tyro  # noqa: E402

from sct_core.config import SCTConfig  # noqa: E402
from sct_core.evaluation.tables import wilson_interval  # noqa: E402
from sct_core.evaluation.traces import load_traces  # noqa: E402
from sct_core.evaluation.tune import StopData, auroc, recommend_stop, select_half, stop_outcome  # noqa: E402
from sct_core.termination_methods import ContrastiveScore, MaskedScore, PearsonScore, change_mask  # noqa: E402

METHODS = ("pearson (paper)", "contrastive", "masked", "masked contrastive")


@dataclass(frozen=True)
class Args:
    dir: Path = Path("results/termination-study")
    negatives: int = 10
    """near-success negatives: the last k frames before the goal first held (warm-up episodes)"""
    keep: float = 0.2
    """fraction of pixels the task mask keeps"""
    max_early_stop: float = 0.05
    recall: float = 0.5
    """share of the select half's goal-holding steps the equal-recall threshold passes"""
    bootstrap: int = 300


def _scorers(z: dict, task: int, args: Args) -> dict:
    warm = (z["kind"] == "warmup") & (z["task"] == task)
    pos, neg = [], []
    for init in np.unique(z["init"][warm]):
        rows = np.flatnonzero(warm & (z["init"] == init))
        goal = z["goal"][rows]
        if not goal.any():
            continue
        first = int(np.argmax(goal))
        pos.append(z["frame"][rows[first]])
        neg.extend(z["frame"][rows[max(0, first - args.negatives) : first]])
    if not pos:
        return {}  # no warm-up success: no memory, the paper's detector has nothing either
    pos = np.asarray(pos, dtype=np.float32)
    neg = np.asarray(neg, dtype=np.float32).reshape(-1, pos.shape[1])
    resets = z["reset_frame"][z["reset_task"] == task].astype(np.float32)
    mask = change_mask(pos, resets, args.keep)
    return {
        METHODS[0]: PearsonScore(pos),
        METHODS[1]: ContrastiveScore(pos, neg),
        METHODS[2]: MaskedScore(pos, mask),
        METHODS[3]: ContrastiveScore(pos, neg, mask),
    }


def method_stopdata(path: Path, args: Args) -> tuple[StopData, dict[str, np.ndarray], float]:
    """StopData of a suite's traces and, per method, its (E, T) score array aligned like S_max."""
    suite = path.stem
    traces = load_traces(path.with_suffix(".parquet"))
    data = StopData.from_traces(traces)
    z = dict(np.load(path))
    min_steps = SCTConfig().min_steps_before_stop
    scores = {m: np.full(data.s_max.shape, np.nan) for m in METHODS}
    ev = z["kind"] == "eval"
    tasks = traces.episode_values("task_id")
    inits = traces.episode_values("init_state")
    cache: dict[int, dict] = {}
    for e in range(data.num_episodes):
        task = int(tasks[e])
        if task not in cache:
            cache[task] = _scorers(z, task, args)
        rows = np.flatnonzero(ev & (z["task"] == task) & (z["init"] == inits[e]))
        frames = z["frame"][rows].astype(np.float32)
        n = data.lengths[e]
        if len(frames) != n:
            raise ValueError(f"{suite}: episode {e} has {len(frames)} frames but {n} trace steps")
        for m, score in cache[task].items():
            s = np.full(n, np.nan)
            s[1:] = score(frames[:-1])  # step t scores the frame after step t-1
            s[:min_steps] = np.nan
            scores[m][e, :n] = s
    paper = scores[METHODS[0]]
    ok = np.isfinite(paper) & np.isfinite(data.s_max)
    drift = float(np.abs(paper[ok] - data.s_max[ok]).max()) if ok.any() else float("nan")
    return data, scores, drift


def _step_auroc(data: StopData, s: np.ndarray) -> float:
    ok = np.isfinite(s)
    return auroc(s[ok], data.goal_now[ok])


def _bootstrap(data: StopData, s: np.ndarray, n: int, rng) -> tuple[float, float]:
    vals = []
    for _ in range(n):
        idx = rng.integers(0, data.num_episodes, data.num_episodes)
        a = _step_auroc(data.subset(idx), s[idx])
        if np.isfinite(a):
            vals.append(a)
    return (float(np.percentile(vals, 2.5)), float(np.percentile(vals, 97.5))) if vals else (np.nan, np.nan)


def _grid(s: np.ndarray) -> list[float]:
    v = s[np.isfinite(s)]
    return sorted(set(np.quantile(v, np.linspace(0.5, 1.0, 201)).tolist())) if len(v) else []


def _with(data: StopData, s: np.ndarray) -> StopData:
    return dataclasses.replace(data, s_max=s)


def _rate(k: int, n: int) -> str:
    if n == 0:
        return "-"
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]"


def _held_out(data: StopData, s: np.ndarray, args: Args) -> tuple[str, str, str, str]:
    sel = select_half(data.episode_ids)
    d_sel, d_rep = _with(data.subset(sel), s[sel]), _with(data.subset(~sel), s[~sel])
    grid = _grid(s[sel])
    outs = [stop_outcome(d_sel, t, 0) for t in grid]
    # equal recall: the threshold that passes `recall` of the select half's goal-holding steps
    ok = np.isfinite(s[sel]) & d_sel.goal_now
    cells = []
    if ok.any():
        o = stop_outcome(d_rep, float(np.quantile(s[sel][ok], 1.0 - args.recall)), 0)
        cells += [_rate(int(o.early.sum()), o.n), _rate(int(o.success.sum()), o.n)]
    else:
        cells += ["-", "-"]
    pick = recommend_stop(outs, args.max_early_stop)
    if pick is None:
        cells += ["-", "-"]
    else:
        o = stop_outcome(d_rep, pick.value, 0)
        cells += [_rate(int(o.early.sum()), o.n), _rate(int(o.success.sum()), o.n)]
    return tuple(cells)


def main() -> None:
    args = tyro.cli(Args)
    rng = np.random.default_rng(0)
    pooled: dict[str, list] = {m: [] for m in METHODS}
    datas = []
    lines = [
        "| suite | method | step AUROC [95% CI] | early stops % (equal recall) | success % (equal recall) | "
        "early stops % (tune, <= 5 % on select) | success % (tune) |",
        "|---|---|---|---|---|---|---|",
    ]
    for path in sorted(args.dir.glob("*.npz")):
        data, scores, drift = method_stopdata(path, args)
        datas.append(data)
        print(
            f"{path.stem}: {data.num_episodes} episodes; paper score recomputed vs trace S_max: "
            f"max |diff| {drift:.2e}"
        )
        for m in METHODS:
            pooled[m].append(scores[m])
            lines.append(_row(path.stem, m, data, scores[m], args, rng))
    if len(datas) > 1:
        width = max(d.s_max.shape[1] for d in datas)
        all_data = _concat(datas, width)
        for m in METHODS:
            s = np.concatenate([_pad(x, width) for x in pooled[m]])
            lines.append(_row("all", m, all_data, s, args, rng))
    print("\n".join(lines))


def _row(suite: str, m: str, data: StopData, s: np.ndarray, args: Args, rng) -> str:
    a = _step_auroc(data, s)
    lo, hi = _bootstrap(data, s, args.bootstrap, rng)
    cells = _held_out(data, s, args)
    return f"| {suite} | {m} | {a:.3f} [{lo:.3f}, {hi:.3f}] | " + " | ".join(cells) + " |"


def _pad(x: np.ndarray, width: int, fill=np.nan) -> np.ndarray:
    out = np.full((x.shape[0], width), fill, dtype=x.dtype if fill is not np.nan else np.float64)
    out[:, : x.shape[1]] = x
    return out


def _concat(datas: list[StopData], width: int) -> StopData:
    return StopData(
        s_max=np.concatenate([_pad(d.s_max, width) for d in datas]),
        goal_now=np.concatenate([_pad(d.goal_now, width, False) for d in datas]),
        **{
            f: np.concatenate([getattr(d, f) for d in datas])
            for f in ("lengths", "last_goal", "ever_goal", "recorded_stop", "episode_ids", "suites")
        },
    )


if __name__ == "__main__":
    main()
