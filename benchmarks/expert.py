"""Success rates of the scripted policy on the embedded benchmark (first-success protocol).

    .venv/bin/python benchmarks/expert.py --config expert            # all suites, 50 init states
    .venv/bin/python benchmarks/expert.py --config default --suites spatial --init-states 10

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
    seed_offset: int = 0

    def __post_init__(self) -> None:
        if self.config not in ("expert", "default"):
            raise ValueError(f"--config must be 'expert' or 'default', got {self.config!r}")
        if not 1 <= self.init_states <= 50:
            raise ValueError(f"--init-states must be in 1..50, got {self.init_states}")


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


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported
    args = tyro.cli(Args)
    import numpy as np

    from sct_core.envs.factory import suites_for
    from sct_core.envs.tabletop import TabletopEnv
    from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig

    cfg = getattr(ScriptedPolicyConfig, args.config)()
    rows = []
    for suite in args.suites or suites_for("embedded"):
        env = TabletopEnv(suite, cameras=(), seed_offset=args.seed_offset)
        policy = ScriptedPolicy(env.action_spec, cfg)
        t0 = time.perf_counter()
        per_task = []
        for task in env.tasks():
            results = [
                run_episode(env, policy, task, k, seed=k)
                for k in tqdm(range(args.init_states), desc=f"{suite}/{task.name}", leave=False)
            ]
            ok = [s for s, _ in results]
            failed = [k for k, s in enumerate(ok) if not s]
            if failed:
                print(f"{suite}/{task.name}: failed init states {failed}", flush=True)
            per_task.append(
                (task.name, float(np.mean(ok)), float(np.mean([n for s, n in results if s] or [0])))
            )
        env.close()
        rate = np.mean([r for _, r, _ in per_task])
        rows.append((suite, rate, per_task, time.perf_counter() - t0))
    print(f"\nscripted policy, config={args.config}, {args.init_states} init states per task\n")
    print("| suite | task | success | mean steps to success |")
    print("|---|---|---|---|")
    for suite, _, per_task, _ in rows:
        for name, r, n in per_task:
            print(f"| {suite} | {name} | {100 * r:.0f} % | {n:.0f} |")
    print("\n| suite | success (mean over tasks) | wall time |")
    print("|---|---|---|")
    for suite, rate, _, wall in rows:
        print(f"| {suite} | {100 * rate:.1f} % | {wall:.0f} s |")


if __name__ == "__main__":
    main()
