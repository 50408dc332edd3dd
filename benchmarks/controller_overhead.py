"""SCT overhead per control step (all modules on) next to the env step time, measured in one run.

    MUJOCO_GL=egl .venv/bin/python benchmarks/controller_overhead.py [--suite spatial] [--episodes 4]

The memory is filled the way an evaluation fills it: successful expert episodes of the task (their
step pairs and success frames), replicated to reach each size. Each row runs the same default-knob
episodes (self-stop protocol with tau = 1 so no episode ends early, gate threshold 1 so the gate
opens in every episode) and reads the per-step timings the runner puts in every StepRecord:
`env` (physics + rendering of the default two 224x224 cameras), `sct` (features, evaluation,
LWME perturbation when the gate is open, termination matching) and `policy`.
Target: mean SCT time <= 5 % of the env step time. Run with OPENBLAS_NUM_THREADS=1 (set below, as
`vla-sct eval` does): multi-threaded BLAS on these small mat-vecs is ~10x slower on a loaded machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as `vla-sct eval` sets it: small mat-vecs

import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from sct_core.config import SCTConfig  # noqa: E402
from sct_core.controller import SCTController, task_key  # noqa: E402
from sct_core.envs.tabletop import TabletopEnv  # noqa: E402
from sct_core.features import features_for  # noqa: E402
from sct_core.memory import ExperienceMemory  # noqa: E402
from sct_core.policies.factory import make_policy  # noqa: E402
from sct_core.runner import Episode, run_episode_delta  # noqa: E402


def seed_memory(env, task_id: int, episodes: int) -> ExperienceMemory:
    pol = make_policy("scripted", env.action_spec, preset="expert")
    cfg = SCTConfig(module_ab=False, module_c=False)
    mem = ExperienceMemory()
    for i in range(episodes):
        ctrl = SCTController(cfg, ExperienceMemory(), features_for(pol, cfg), env.action_spec)
        _, delta = run_episode_delta(env, pol, ctrl, task_id, 40 + i, i)
        mem.merge(delta)
    return mem


def grown(base: ExperienceMemory, key: str, steps: int) -> ExperienceMemory:
    """`base` replicated until it holds about `steps` step pairs (images replicated alike)."""
    mem = ExperienceMemory(capacity_steps_per_task=max(steps, 1), capacity_images_per_task=10_000)
    while mem.num_steps(key) < steps:
        mem.merge(base)
    return mem


def measure(env, mem: ExperienceMemory, task_id: int, episodes: int, max_steps: int) -> dict:
    pol = make_policy("scripted", env.action_spec, preset="default")
    cfg = dataclasses.replace(SCTConfig(), quality_threshold=1.0, tau=1.0)
    t = {"env": [], "sct": [], "policy": [], "sct_perturbed": [], "sct_plain": []}
    for i in range(episodes):
        ctrl = SCTController(cfg, mem, features_for(pol, cfg), env.action_spec)
        ep = Episode(env, pol, ctrl, task_id, i, seed=i, protocol="self-stop", max_steps=max_steps)
        ep.start()
        while not ep.done:
            r = ep.step()
            if r is None:
                raise RuntimeError(ep.result.error)
            for k in ("env", "sct", "policy"):
                t[k].append(r.timings[k])
            t["sct_perturbed" if r.lwme is not None else "sct_plain"].append(r.timings["sct"])
    return {k: 1e3 * float(np.mean(v)) if v else float("nan") for k, v in t.items()} | {
        "perturbed_frac": len(t["sct_perturbed"]) / len(t["sct"])
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="spatial")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--max-steps", type=int, default=150)
    ap.add_argument("--sizes", default="0,1000,5000,20000", help="memory step pairs per task")
    args = ap.parse_args()
    env = TabletopEnv(args.suite)
    key = task_key(env.tasks()[args.task])
    base = seed_memory(env, args.task, 5)
    table = Table(title=f"SCT overhead per control step, {args.suite} task {args.task}, all modules on")
    cols = ["memory pairs", "images", "env ms", "policy ms", "SCT ms (all steps)", "SCT / env",
            "SCT ms gate-open steps", "SCT ms other steps", "gate-open steps"]  # fmt: skip
    for c in cols:
        table.add_column(c, justify="right")
    for size in (int(s) for s in args.sizes.split(",")):
        mem = grown(base, key, size) if size else ExperienceMemory()
        m = measure(env, mem, args.task, args.episodes, args.max_steps)
        table.add_row(
            str(mem.num_steps(key)),
            str(mem.num_images(key)),
            f"{m['env']:.2f}",
            f"{m['policy']:.2f}",
            f"{m['sct']:.2f}",
            f"{100 * m['sct'] / m['env']:.1f} %",
            f"{m['sct_perturbed']:.2f}",
            f"{m['sct_plain']:.2f}",
            f"{100 * m['perturbed_frac']:.0f} %",
        )
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
