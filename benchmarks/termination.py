"""Termination-detection speed: vectorised scoring vs a naive per-memory np.corrcoef loop vs the
memory-bandwidth floor (reading the float32 memory matrix once), measured side by side.

    .venv/bin/python benchmarks/termination.py            # N in {100, 1000, 10000}, 64² gray and 224²x3
    .venv/bin/python benchmarks/termination.py --counts 100 1000

The 224x224x3 matrix at N = 10 000 is 6 GB of float32: make sure the machine has the memory.
All candidates run once per round, interleaved; times are the minimum over rounds, ratios the
median of the within-round ratios (fair when other load on the machine comes and goes).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import tyro
from tqdm import tqdm

from sct_core.process_env import configure_process

if TYPE_CHECKING:
    import numpy as np

    from sct_core.termination import Preprocess

TASK = "bench"
IMAGE_SHAPE = (224, 224, 3)  # what the camera gives; Preprocess decides what is compared


@dataclass(frozen=True)
class Args:
    counts: tuple[int, ...] = (100, 1_000, 10_000)
    """memory sizes N"""
    naive_max: int = 1_000
    """the naive loop is timed over at most this many memories and scaled linearly beyond"""
    min_time: float = 1.0
    """seconds of repeats per measurement (at least 3 repeats)"""
    distinct_images: int = 64
    """distinct random images cycled to fill the memory (content does not change the cost)"""


def timed_rounds(fns: dict, min_time: float) -> dict[str, np.ndarray]:
    """Seconds of each fn() per round, all fns run once per round (at least 3 rounds, about
    min_time in all). Interleaving gives every candidate the same background load, so ratios
    taken within a round stay fair on a busy machine."""
    import numpy as np

    times: dict[str, list[float]] = {name: [] for name in fns}
    start = time.perf_counter()
    rounds = 0
    while rounds < 3 or time.perf_counter() - start < min_time:
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
        rounds += 1
    return {name: np.array(t) for name, t in times.items()}


def run_case(pre: Preprocess, n: int, pool: np.ndarray, query: np.ndarray, args: Args) -> dict:
    import numpy as np

    from sct_core.termination import TerminationDetector

    det = TerminationDetector(0.9, pre)
    chunk = max(1, n // 20)
    for start in tqdm(range(0, n, chunk), desc=f"filling N={n} {label(pre)}", leave=False):
        det.extend([pool[i % len(pool)] for i in range(start, min(n, start + chunk))], TASK)
    x = det.vector(query, TASK)
    rows = det.matrix(TASK)  # the very matrix the detector scores
    # Naive: what one writes without the standardised matrix (vectors already preprocessed).
    xq = pre(query).astype(np.float64)
    m = min(n, args.naive_max)
    mem_vecs = [pre(pool[i % len(pool)]).astype(np.float64) for i in range(m)]

    def naive():
        return max(range(m), key=lambda i: np.corrcoef(xq, mem_vecs[i])[0, 1])

    assert det.best_match(query, TASK).index % len(pool) == naive() % len(pool)  # same answer
    t = timed_rounds(
        {
            # the floor: the fastest pure read of the matrix (numpy reductions, one thread)
            "sum0": lambda: np.add.reduce(rows, axis=0),
            "max": lambda: rows.max(),
            "sum": lambda: rows.sum(),
            "vec": lambda: int(np.argmax(det.scores_of(x, TASK))),
            "e2e": lambda: det.best_match(query, TASK),
            "naive": naive,
        },
        args.min_time,
    )
    floor = np.minimum.reduce([t["sum0"], t["max"], t["sum"]])
    naive_t = t["naive"] * n / m
    return dict(
        n=n,
        label=label(pre),
        mb=rows.nbytes / 1e6,
        floor=floor.min(),
        vec=t["vec"].min(),
        e2e=t["e2e"].min(),
        naive=naive_t.min(),
        vec_floor=float(np.median(t["vec"] / floor)),
        naive_vec=float(np.median(naive_t / t["vec"])),
        naive_floor=float(np.median(naive_t / floor)),
        rounds=len(floor),
        naive_scaled=n > m,
    )


def label(pre: Preprocess) -> str:
    size = "224x224" if pre.size is None else f"{pre.size}x{pre.size}"
    return f"{size} {'gray' if pre.grayscale else 'RGB'}"


def main() -> None:
    # One BLAS thread (as the eval workers run), so the mat-vec and the one-threaded floor compare
    # like with like on a shared machine; export OPENBLAS_NUM_THREADS to override.
    configure_process()  # before numpy's BLAS is loaded
    args = tyro.cli(Args)
    import numpy as np

    from sct_core.termination import Preprocess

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
        "| naive/vec | naive/floor | rounds |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        star = "*" if r["naive_scaled"] else ""
        print(
            f"| {r['label']} | {r['n']} | {r['mb']:.1f} | {r['floor'] * ms:.3f} | {r['vec'] * ms:.3f} | "
            f"{r['vec_floor']:.2f} | {r['e2e'] * ms:.3f} | {r['naive'] * ms:.1f}{star} | "
            f"{r['naive_vec']:.0f} | {r['naive_floor']:.0f} | {r['rounds']} |"
        )
    print("\nTimes: minimum over the rounds. Ratios: median over rounds of the ratio within a round.")
    print(f"* naive loop timed on {args.naive_max} memories and scaled linearly to N.")
    print("vectorised: one float32 mat-vec + argmax on a prepared query; best_match adds preprocessing.")
    threads = os.environ["OPENBLAS_NUM_THREADS"]
    print("floor: fastest of np.add.reduce(axis=0) / max / sum over the matrix (one thread);")
    print(f"vectorised: OpenBLAS sgemv with OPENBLAS_NUM_THREADS={threads}.")
    print("naive/floor: the speed-up a float32 scan that only reads the matrix once could reach.")


if __name__ == "__main__":
    main()
