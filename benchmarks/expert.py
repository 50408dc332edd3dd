"""Success rates of the scripted policy, per task (first-success protocol), embedded or LIBERO.

    .venv/bin/python benchmarks/expert.py --config expert            # all suites, 50 init states
    .venv/bin/python benchmarks/expert.py --config default --suites spatial --init-states 10
    MUJOCO_GL=egl .venv/bin/python benchmarks/expert.py --env libero --suites libero_spatial \
        --init-states 10 --json docs/results/libero_expert/libero_spatial.json  # LIBERO, states 0-9
    MUJOCO_GL=egl .venv/bin/python benchmarks/expert.py --env libero --suites libero_spatial \
        --tasks 5 --states 1 4 --trace --frames /tmp/frames   # one line per move, a PNG per move

Each episode: reset(task, k), policy.reset(task, seed=k), act/step until the goal holds (success)
or the task's step limit (failure). Rendering is off (the policy reads privileged state only).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import tyro
from tqdm import tqdm

from sct_core.process_env import configure_process

if TYPE_CHECKING:
    from sct_core.envs.tabletop import TabletopEnv
    from sct_core.policies.scripted import ScriptedPolicy


@dataclass(frozen=True)
class Args:
    config: str = "expert"  # "expert" | "default"
    suites: tuple[str, ...] = ()
    """Suites to run (empty: every suite of the embedded benchmark)."""
    init_states: int = 50
    """the first N init states of each task"""
    states: tuple[int, ...] = ()
    """these init states instead of the first N (e.g. the failing ones while iterating)"""
    first_state: int = 0
    """start the first-N range here (--first-state 10 --init-states 20: states 10-29)"""
    seed_offset: int = 0
    env: str = "embedded"
    """embedded | libero (LIBERO's stored init states; the scripted stand-in's LIBERO variant)"""
    tasks: tuple[int, ...] = ()
    """task ids (empty: all)"""
    json: str = ""
    """also write the per-task results (and the command's arguments) to this JSON file"""
    trace: bool = False
    """print one line per move change of every episode (benchmarks/expert_trace.py)"""
    frames: str = ""
    """with --trace: save an agentview PNG at each move change into this folder"""

    def __post_init__(self) -> None:
        if self.config not in ("expert", "default"):
            raise ValueError(f"--config must be 'expert' or 'default', got {self.config!r}")
        if not 1 <= self.init_states <= 50 or not 0 <= self.first_state <= 50 - self.init_states:
            raise ValueError(
                f"--first-state + --init-states must stay in 0..50, "
                f"got {self.first_state} + {self.init_states}"
            )
        if any(not 0 <= k < 50 for k in self.states):
            raise ValueError(f"--states must be init states in 0..49, got {self.states}")
        if self.frames and not self.trace:
            raise ValueError("--frames needs --trace")
        if self.env not in ("embedded", "libero"):
            raise ValueError(f"--env must be 'embedded' or 'libero', got {self.env!r}")


def describe(args: Args) -> str:
    """The init states a run used, as the table's header says them."""
    if args.states:
        return ", ".join(map(str, args.states))
    return f"{args.first_state}-{args.first_state + args.init_states - 1}"


def run_episode(
    env: TabletopEnv, policy: ScriptedPolicy, task, init_state: int, seed: int
) -> tuple[bool, int]:
    """First-success protocol: the episode ends at the first step where the goal holds."""
    obs = env.reset(task.task_id, init_state)
    policy.reset(task, seed)
    for t in range(task.max_steps):
        obs = env.step(policy.act(obs))
        if env.goal_holds():
            return True, t + 1
    return False, task.max_steps


def make(args: Args, suite: str, cfg):
    """(env without cameras, the env's scripted expert) for one suite."""
    from sct_core.data.collect import expert_policy
    from sct_core.envs.factory import make_env
    from sct_core.envs.tabletop import TabletopEnv

    if args.env == "libero":
        env = make_env("libero", suite, cameras=())
    else:
        env = TabletopEnv(suite, cameras=(), seed_offset=args.seed_offset)
    return env, expert_policy(args.env, env.action_spec, cfg)


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported
    args = tyro.cli(Args)
    import json
    import sys
    from functools import partial

    import numpy as np
    from expert_trace import traced_episode

    from sct_core.envs.factory import suites_for
    from sct_core.policies.scripted import ScriptedPolicyConfig

    cfg = getattr(ScriptedPolicyConfig, args.config)()
    rows = []
    for suite in args.suites or suites_for(args.env):
        env, policy = make(args, suite, cfg)
        t0 = time.perf_counter()
        per_task = []
        for task in env.tasks():
            if args.tasks and task.task_id not in args.tasks:
                continue
            states = list(args.states) or list(range(args.first_state, args.first_state + args.init_states))
            episode = partial(traced_episode, frames=args.frames) if args.trace else run_episode
            results = [
                episode(env, policy, task, k, seed=k)
                for k in tqdm(states, desc=f"{suite}/{task.name}"[:60], leave=False, disable=args.trace)
            ]
            ok = [s for s, _ in results]
            failed = [k for k, s in zip(states, ok, strict=True) if not s]
            print(f"{suite}/{task.name}: {sum(ok)}/{len(ok)}, failed init states {failed}", flush=True)
            per_task.append(
                {
                    "task": task.task_id,
                    "name": task.name,
                    "successes": int(sum(ok)),
                    "episodes": len(ok),
                    "mean_steps_to_success": float(np.mean([n for s, n in results if s] or [0])),
                    "init_states": states,
                    "failed_init_states": failed,
                }
            )
        env.close()
        rate = np.mean([r["successes"] / r["episodes"] for r in per_task])
        rows.append(
            {"suite": suite, "success": float(rate), "tasks": per_task, "wall_s": time.perf_counter() - t0}
        )
    print(f"\nscripted policy ({args.env}), config={args.config}, init states {describe(args)} per task\n")
    print("| suite | task | success | mean steps to success |")
    print("|---|---|---|---|")
    for row in rows:
        for r in row["tasks"]:
            print(
                f"| {row['suite']} | {r['task']}: {r['name']} | {r['successes']}/{r['episodes']} "
                f"({100 * r['successes'] / r['episodes']:.0f} %) | {r['mean_steps_to_success']:.0f} |"
            )
    print("\n| suite | success (mean over tasks) | wall time |")
    print("|---|---|---|")
    for row in rows:
        print(f"| {row['suite']} | {100 * row['success']:.1f} % | {row['wall_s']:.0f} s |")
    if args.json:
        from sct_core.atomic import atomic_write_text
        from sct_core.provenance import host_provenance

        host = host_provenance()  # the commit it ran at, and whether the checkout had changes
        out = {
            "commit": host["commit"],
            "dirty": host["dirty"],
            "host": host,
            "command": " ".join(["benchmarks/expert.py", *sys.argv[1:]]),
            "args": vars(args),
            "suites": rows,
        }
        atomic_write_text(args.json, json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
