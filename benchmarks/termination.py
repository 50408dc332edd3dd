"""Termination-detection speed: vectorised scoring vs a naive per-memory np.corrcoef loop vs the
memory-bandwidth floor (reading the float32 memory matrix once), measured side by side.

    .venv/bin/python benchmarks/termination.py            # N in {100, 1000, 10000}, 64² gray and 224²x3
    .venv/bin/python benchmarks/termination.py --counts 100 1000

The 224x224x3 matrix at N = 10 000 is 6 GB of float32: make sure the machine has the memory.
Times are the minimum over repeats (least disturbed by other load on the machine).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import tyro
from tqdm import tqdm

from sct_core.termination import Preprocess, TerminationDetector

TASK = "bench"
IMAGE_SHAPE = (224, 224, 3)  # what the camera gives; Preprocess decides what is compared


@dataclass(frozen=True)
class Args:
    counts: tuple[int, ...] = (100, 1_000, 10_000)
    """memory sizes N"""
    naive_max: int = 1_000
    """the naive loop is timed over at most this many memories and scaled linearly beyond"""
    min_time: float = 0.3
    """seconds of repeats per measurement (at least 3 repeats)"""
    distinct_images: int = 64
    """distinct random images cycled to fill the memory (content does not change the cost)"""


def best_time(fn, min_time: float) -> float:
    """Minimum seconds of fn() over repeats lasting about min_time (at least 3)."""
    times: list[float] = []
    start = time.perf_counter()
    while len(times) < 3 or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def read_floor(rows: np.ndarray, min_time: float) -> float:
    """Time to stream the matrix through the CPU once: the fastest of a few pure-read reductions."""
    kernels = (lambda: np.add.reduce(rows, axis=0), lambda: rows.max(), lambda: rows.sum())
    return min(best_time(k, min_time) for k in kernels)


def run_case(pre: Preprocess, n: int, pool: np.ndarray, query: np.ndarray, args: Args) -> dict:
    det = TerminationDetector(0.9, pre)
    chunk = max(1, n // 20)
    for start in tqdm(range(0, n, chunk), desc=f"filling N={n} {label(pre)}", leave=False):
        det.extend([pool[i % len(pool)] for i in range(start, min(n, start + chunk))], TASK)
    x = det.vector(query, TASK)
    rows = det.matrix(TASK)  # the very matrix the detector scores
    floor = read_floor(rows, args.min_time)
    vec = best_time(lambda: int(np.argmax(det.scores_of(x, TASK))), args.min_time)
    e2e = best_time(lambda: det.best_match(query, TASK), args.min_time)
    # Naive: what one writes without the standardised matrix (vectors already preprocessed).
    xq = pre(query).astype(np.float64)
    m = min(n, args.naive_max)
    mem_vecs = [pre(pool[i % len(pool)]).astype(np.float64) for i in range(m)]

    def naive():
        return max(range(m), key=lambda i: np.corrcoef(xq, mem_vecs[i])[0, 1])

    naive_t = best_time(naive, min(args.min_time, 0.1)) * n / m
    assert det.best_match(query, TASK).index % len(pool) == naive() % len(pool)  # same answer
    return dict(
        n=n,
        label=label(pre),
        mb=rows.nbytes / 1e6,
        floor=floor,
        vec=vec,
        e2e=e2e,
        naive=naive_t,
        naive_scaled=n > m,
    )


def label(pre: Preprocess) -> str:
    size = "224x224" if pre.size is None else f"{pre.size}x{pre.size}"
    return f"{size} {'gray' if pre.grayscale else 'RGB'}"


def main(args: Args) -> None:
    rng = np.random.default_rng(0)
    pool = rng.integers(0, 256, size=(args.distinct_images, *IMAGE_SHAPE), dtype=np.uint8)
    query = pool[3] // 2 + rng.integers(0, 128, size=IMAGE_SHAPE, dtype=np.uint8)
    rows = []
    for pre in (Preprocess(64, True), Preprocess(None, False)):
        for n in args.counts:
            rows.append(run_case(pre, n, pool, query, args))
    ms = 1e3
    print(
        "| image | N | matrix MB | floor ms | vectorised ms | vec/floor | best_match ms | naive ms "
        "| naive/vec | naive/floor |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        star = "*" if r["naive_scaled"] else ""
        print(
            f"| {r['label']} | {r['n']} | {r['mb']:.1f} | {r['floor'] * ms:.3f} | {r['vec'] * ms:.3f} | "
            f"{r['vec'] / r['floor']:.2f} | {r['e2e'] * ms:.3f} | {r['naive'] * ms:.1f}{star} | "
            f"{r['naive'] / r['vec']:.0f} | {r['naive'] / r['floor']:.0f} |"
        )
    print(f"\n* naive loop timed on {args.naive_max} memories and scaled linearly to N.")
    print("vectorised: one float32 mat-vec + argmax on a prepared query; best_match adds preprocessing.")
    print("naive/floor bounds naive/vec for any implementation that must read the float32 matrix.")


if __name__ == "__main__":
    main(tyro.cli(Args))
