"""LIBERO adapter benchmark: env creation, reset, steps/s per camera setting, and the scripted
stand-in's success per task (first-success protocol, the suite's step limit).

    .venv/bin/python benchmarks/libero_env.py --suite spatial --init-states 5
    .venv/bin/python benchmarks/libero_env.py --suite object --tasks 0 1 --skip-speed

Prints markdown tables (the numbers in docs/libero.md come from here) and, with --frame, saves one
agentview frame of the suite's first task.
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
    from sct_core.envs.libero import LiberoEnv
    from sct_core.policies.scripted_libero import LiberoScriptedPolicy


@dataclass(frozen=True)
class Args:
    suite: str = "spatial"
    tasks: tuple[int, ...] = ()
    """Task ids for the stand-in success table (empty: all tasks of the suite)."""
    init_states: int = 5
    """Stored initial states per task (the first N, as OpenVLA's eval takes them in order)."""
    preset: str = "expert"
    """Scripted stand-in preset: expert (no failure knobs) or default (VLA-like failures)."""
    speed_steps: int = 40
    skip_speed: bool = False
    frame: str = ""
    """Where to save one agentview frame (e.g. docs/scenes/libero_spatial.png); empty: none."""


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def _read_all(obs) -> None:
    """Read every camera's frame: the env renders a frame only when it is read."""
    for img in obs.images.values():
        assert img.ndim == 3


def speed_table(args: Args) -> None:
    import numpy as np
    from PIL import Image

    from sct_core.envs.libero import LiberoEnv

    rows = []
    for label, kw in (
        ("agentview + wrist, 256 -> 224 (OpenVLA)", {"cameras": ("agentview", "wrist")}),
        ("agentview, 256 -> 224 (OpenVLA)", {"cameras": ("agentview",)}),
        ("agentview, rendered at 224", {"cameras": ("agentview",), "openvla_preprocessing": False}),
        ("agentview + wrist, full quality", {"cameras": ("agentview", "wrist"), "render_quality": "full"}),
        (
            "agentview + wrist, rendered at 64",
            {"cameras": ("agentview", "wrist"), "image_size": 64, "openvla_preprocessing": False},
        ),
        ("no camera (state only)", {"cameras": ()}),
    ):
        env, t_ctor = _timed(lambda kw=kw: LiberoEnv(args.suite, **kw))
        _, t_first = _timed(lambda env=env: env.reset(0, 0))  # builds the scene and the renderer
        resets = [_timed(lambda env=env, k=k: env.reset(0, k))[1] for k in (1, 2, 3)]
        rng = np.random.default_rng(0)
        actions = np.concatenate(
            [rng.uniform(-0.5, 0.5, (args.speed_steps, 6)), -np.ones((args.speed_steps, 1))], 1
        )
        _, t_steps = _timed(lambda env=env, actions=actions: [_read_all(env.step(a)) for a in actions])
        rows.append((label, t_ctor + t_first, float(np.mean(resets)), args.speed_steps / t_steps))
        if args.frame and kw.get("cameras") == ("agentview", "wrist") and "render_quality" not in kw:
            obs = env.reset(0, 0)
            os.makedirs(os.path.dirname(args.frame) or ".", exist_ok=True)
            tmp = args.frame + ".tmp.png"
            Image.fromarray(obs.images["agentview"]).save(tmp)
            os.replace(tmp, args.frame)
        env.close()
    print(f"\n### Speed ({args.suite}, task 0; {args.speed_steps} random steps)\n")
    print("| cameras | first env + scene (s) | reset (s) | steps/s |")
    print("|---|---:|---:|---:|")
    for label, t_build, t_reset, sps in rows:
        print(f"| {label} | {t_build:.1f} | {t_reset:.2f} | {sps:.1f} |")


def episode(env: LiberoEnv, policy: LiberoScriptedPolicy, task_id: int, init_state: int) -> tuple[bool, int]:
    """One first-success episode: (goal reached, control steps taken)."""
    spec = env.tasks()[task_id]
    obs = env.reset(task_id, init_state)
    policy.reset(spec, seed=init_state)
    for t in range(1, spec.max_steps + 1):
        obs = env.step(policy.act(obs))
        if env.goal_holds():
            return True, t
    return False, spec.max_steps


def success_table(args: Args) -> None:
    import numpy as np

    from sct_core.envs.libero import LiberoEnv
    from sct_core.policies.scripted import ScriptedPolicyConfig
    from sct_core.policies.scripted_libero import LiberoScriptedPolicy

    env = LiberoEnv(args.suite, cameras=())
    config = getattr(ScriptedPolicyConfig, args.preset)()
    policy = LiberoScriptedPolicy(env.action_spec, config)
    tasks = env.tasks()
    ids = args.tasks or tuple(range(len(tasks)))
    results = {}
    for tid in tqdm(ids, desc=f"{args.suite} tasks"):
        runs = [
            episode(env, policy, tid, k) for k in range(min(args.init_states, tasks[tid].num_init_states))
        ]
        results[tid] = ([ok for ok, _ in runs], [n for _, n in runs])
    env.close()
    print(f"\n### Scripted stand-in ({args.preset}) on {env.suite}, init states 0-{args.init_states - 1}\n")
    print("| task | instruction | goal | success | mean steps (successes) |")
    print("|---:|---|---|---:|---:|")
    total = []
    for tid, (outcomes, lengths) in results.items():
        spec = tasks[tid]
        goal = " & ".join(f"{g.predicate}({', '.join(g.args)})" for g in spec.subgoals)
        wins = [n for n, ok in zip(lengths, outcomes, strict=True) if ok]
        mean = f"{np.mean(wins):.0f}" if wins else "-"
        print(f"| {tid} | {spec.instruction} | {goal} | {sum(outcomes)}/{len(outcomes)} | {mean} |")
        total += outcomes
    print(f"\noverall: {sum(total)}/{len(total)} = {100 * np.mean(total):.0f} %")


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported
    args = tyro.cli(Args)
    if not args.skip_speed:
        speed_table(args)
    if args.init_states > 0:
        success_table(args)


if __name__ == "__main__":
    main()
