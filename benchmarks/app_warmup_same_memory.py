"""Check (not a timing): the app's background warm-up (`app.warmup_background`: a spawned process,
one torch thread) gives the memory of the foreground one (`sct_core.warmup.run_warmup` in this
process, torch's default threads) for a policy, bit for bit. tests/test_app_warmup_background.py
checks it for the scripted policy; this runs the tiny VLA (a minute or two on 2 cores).

    .venv/bin/python benchmarks/app_warmup_same_memory.py [--policy tinyvla] [--episodes 2]
"""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path

from sct_core.process_env import configure_process


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", default="tinyvla")
    parser.add_argument("--episodes", type=int, default=2)
    args = parser.parse_args()
    configure_process()
    here_dir = Path(__file__).resolve().parent  # sys.path[0]: its app.py would shadow the app package
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here_dir]
    import numpy as np
    import torch

    from app.warmup_background import BackgroundWarmUp, WarmUpJob
    from sct_core.memory import ExperienceMemory
    from sct_core.policies.spec import PolicySpec
    from sct_core.stack import RunSpec, build_stack
    from sct_core.warmup import run_warmup

    spec = RunSpec(policy=PolicySpec(name=args.policy), record="none")
    got, done = {}, threading.Event()

    def on_message(kind: str, *values) -> None:
        if kind in ("done", "error"):
            got[kind] = values
            done.set()

    with build_stack(spec, memory=ExperienceMemory()) as stack:
        job = WarmUpJob(spec, stack.controller.config, 0, args.episodes, (0,), 0)
        BackgroundWarmUp(job, on_message)  # runs beside the foreground one below
        here, successes, total = run_warmup(stack, stack.task(0), args.episodes, exclude=(0,), base_seed=0)
        key = stack.task(0).key
        done.wait(1800)
    if "done" not in got:
        raise SystemExit(f"background warm-up: {got.get('error')}")
    there = got["done"][0]
    threads = torch.get_num_threads()
    print(
        f"{args.policy}, {key}: {successes}/{total} warm-up episodes succeeded; torch threads here: {threads}"
    )
    for name in ("features", "actions", "success_images"):
        a, b = getattr(here, name)(key), getattr(there, name)(key)
        same = a.shape == b.shape and np.array_equal(a, b)
        print(f"{name}: foreground {a.shape}, background {b.shape}: {'identical' if same else 'DIFFERENT'}")


if __name__ == "__main__":
    main()
