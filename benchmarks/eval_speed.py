"""Evaluation speed against the physics floor, every figure of issue 22 measured in one run on this host.

    MUJOCO_GL=egl .venv/bin/python benchmarks/eval_speed.py [--quick] [--out speed.json]

Figures (embedded `--suite spatial`, task 0; per control step unless said otherwise):
- physics floor: the `mj_step` x substeps of a control step (the scripted expert's steps, camera-less);
- env: steps/s of the bare env with each camera set, every camera read each step (what a consumer
  at every step costs), and the two cameras declared but never read (frames on demand);
- model call: one tiny-VLA `predict_chunk` (preprocessed inputs; per action: / open-loop steps);
- SCT: `SCTController.step` (features, scoring, gate, LWME, termination) with 1 k and 20 k memory
  pairs, gate opened every step, images read before timing (no rendering in it);
- eval: whole episodes of the tiny VLA, modules none and all (successes) and none on a failed
  episode, `--record none`, one process (what one `--workers 1` worker does per step):
  `Episode.step()` plus the episode's memory delta, with the policy / SCT / env / memory split;
- start-up: `vla-sct eval` wall time minus its episodes' wall time (imports, model load, plan);
- app: steps/s of the live app (scripted stand-in, its default cameras and recording) without a
  browser and with one headless Chromium client (Playwright, executable /usr/bin/chromium).

Ratios are to the floor measured in the same run. To compare two commits, run this file with
`PYTHONPATH=<other checkout>` so that `sct_core` and `app` come from there (docs/performance.md).
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from sct_core.process_env import configure_process

HERE = Path(__file__).resolve().parent
SUITE, TASK = "spatial", 0


@functools.cache
def _load(name: str):
    """A sibling benchmark module by file (benchmarks/ is no package; `app.py` would shadow `app`)."""
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", HERE / f"{name}.py")
    module = sys.modules[spec.name] = importlib.util.module_from_spec(spec)  # dataclasses look it up
    spec.loader.exec_module(module)
    return module


def _expert_steps(env, steps: int, on_obs=lambda obs: None) -> float:
    """Seconds for `steps` steps of the scripted expert on task 0 (`benchmarks/env.py`'s loop),
    `on_obs(obs)` called on every observation as a consumer would."""
    return steps / _load("env").steps_per_second(env, steps, on_obs)


class PhysicsClock:
    """The time an env spends in its control steps' own physics (`mj_step` x substeps, not a
    reset's settling), timed around the env's physics call: the floor of exactly those steps."""

    def __init__(self, env) -> None:
        from sct_core.envs.tabletop.env import SUBSTEPS

        inner, self.spent = env._physics_steps, []

        def timed(n: int) -> None:
            t0 = time.perf_counter()
            inner(n)
            if n == SUBSTEPS:
                self.spent.append(time.perf_counter() - t0)

        env._physics_steps = timed

    def ms(self) -> float:
        return 1e3 * statistics.fmean(self.spent)


def physics_floor(steps: int) -> float:
    """ms of `mj_step` x substeps per control step (the expert's steps, no camera)."""
    from sct_core.envs.tabletop.env import TabletopEnv

    env = TabletopEnv(SUITE, cameras=())
    clock = PhysicsClock(env)
    _expert_steps(env, steps)
    env.close()
    return clock.ms()


def env_rates(steps: int) -> dict[str, dict[str, float]]:
    """Bare env steps/s per camera set (each camera read every step) and with both declared but
    unread, each with the physics floor of its own steps."""
    from sct_core.envs.tabletop.env import TabletopEnv

    out = {}
    for label, cams, read in [
        ("none", (), ()),
        ("agentview", ("agentview",), ("agentview",)),
        ("agentview+wrist", ("agentview", "wrist"), ("agentview", "wrist")),
        ("agentview+wrist declared, none read", ("agentview", "wrist"), ()),
    ]:
        env = TabletopEnv(SUITE, cameras=cams)
        env.reset(TASK, 0)
        clock = PhysicsClock(env)
        seconds = _expert_steps(env, steps, lambda obs, read=read: [obs.images[c] for c in read])
        out[label] = {"steps_per_s": steps / seconds, "floor_ms": clock.ms()}
        env.close()
    return out


def _tiny_vla(env):
    from sct_core.policies.factory import make_policy

    return make_policy("tinyvla", env.action_spec, suite=SUITE)


def model_call(reps: int) -> dict[str, float]:
    """Median ms of one tiny-VLA model call (`predict_chunk` on preprocessed inputs)."""
    from sct_core.envs.tabletop.env import TabletopEnv

    env = TabletopEnv(SUITE, cameras=("agentview", "wrist"))
    policy = _tiny_vla(env)
    obs = env.reset(TASK, 0)
    image, wrist, proprio = policy.observation_inputs(obs)
    env.close()
    times = []
    for _ in range(reps + 1):
        t0 = time.perf_counter()
        policy.predict_chunk(image, obs.instruction, None, wrist, proprio)
        times.append(time.perf_counter() - t0)
    call = 1e3 * statistics.median(times[1:])
    return {
        "call_ms": call,
        "open_loop_steps": policy.open_loop_steps,
        "per_action_ms": call / policy.open_loop_steps,
    }


def synthetic_memory(key: str, pairs: int, dim: int, frames):
    """`pairs` (feature, action) pairs (random unit features of `dim`) and one success image per
    150 pairs (an episode's worth), the images taken from `frames`: search cost, not content."""
    import numpy as np

    from sct_core.memory import ExperienceMemory

    rng = np.random.default_rng(0)
    feats = rng.standard_normal((pairs, dim)).astype(np.float32)
    feats /= np.linalg.norm(feats, axis=1, keepdims=True)
    mem = ExperienceMemory(capacity_steps_per_task=max(pairs, 1), capacity_images_per_task=1000)
    mem.extend(key, feats, rng.uniform(-1, 1, (pairs, 7)).astype(np.float32))
    n_images = max(1, pairs // 150)
    mem.add_images(key, np.stack([frames[i % len(frames)] for i in range(n_images)]))
    return mem


def _scene_frames(env, n: int = 10):
    return [env.reset(TASK, k).images["agentview"] for k in range(n)]


def sct_cost(sizes: tuple[int, ...], steps: int) -> dict[int, float]:
    """Mean ms of `SCTController.step` (all modules, gate opened every step, no stop) per memory
    size, on the expert's observations with their images read before the clock starts."""
    import dataclasses

    import numpy as np

    from sct_core.config import SCTConfig, with_modules
    from sct_core.envs.tabletop.env import TabletopEnv
    from sct_core.features import features_for
    from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig
    from sct_core.stack import new_controller

    env = TabletopEnv(SUITE, cameras=("agentview",))
    task = env.tasks()[TASK]
    frames = _scene_frames(env)
    policy = ScriptedPolicy(env.action_spec, ScriptedPolicyConfig.expert())
    cfg = with_modules(dataclasses.replace(SCTConfig(), quality_threshold=1.0, tau=1.0), "all")
    features = features_for(policy, cfg)
    out = {}
    for size in sizes:
        memory = synthetic_memory(task.key, size, features.dim, frames)
        controller = new_controller(cfg, memory, features, env.action_spec)
        rng, spent, k = np.random.default_rng(0), [], 0
        while len(spent) < steps:
            obs = env.reset(TASK, k)
            policy.reset(task, k)
            controller.reset(task, obs, env.action_spec)
            for _ in range(task.max_steps):
                _ = obs.images["agentview"]  # drawn outside the clock
                action = policy.act(obs)
                t0 = time.perf_counter()
                decision = controller.step(obs, action, rng)
                spent.append(time.perf_counter() - t0)
                obs = env.step(decision.final_action)
                if env.goal_holds() or len(spent) >= steps:
                    break
            k += 1
        out[size] = 1e3 * statistics.fmean(spent[5:])
    env.close()
    return out


EVAL_ROWS = (  # (label, modules row, initial states of task 0)
    ("none", "none", range(100)),  # the tiny VLA succeeds on task 0's states 0-5 (48-58 steps)
    ("all", "all", range(100)),
    ("none, a failed episode", "none", (7,)),  # fails (220 steps) at its seed, 1 torch thread
)


def eval_steps(rows, steps: int, pairs: int) -> dict[str, dict[str, float]]:
    """Per-step wall time of whole episodes of the tiny VLA for each of `rows` (`EVAL_ROWS`), one
    stack as one eval worker, `--record none`: `Episode.step()` plus each finished episode's
    `memory_delta()` of the parts an eval row keeps (v of a success's steps is computed there,
    on demand; the baseline keeps nothing), over the episodes of the row's states until `steps`
    steps are done; with the runner's policy / SCT / env split, the memory delta's share and the
    frames drawn per step. The memory: `pairs` synthetic pairs of the policy's features and the
    task's success frames."""
    import numpy as np

    from sct_core.episode_memory import MemoryParts
    from sct_core.policies.spec import PolicySpec
    from sct_core.records import episode_seed
    from sct_core.stack import RunSpec, build_stack

    spec = RunSpec(suite=SUITE, policy=PolicySpec(name="tinyvla"), record="none")
    out = {}
    with build_stack(spec.replace(modules="none")) as stack:
        task = stack.task(TASK)
        frames = _scene_frames(stack.env)
        dim = np.asarray(stack.features(stack.env.reset(TASK, 0))).size
        memory = synthetic_memory(task.key, pairs, dim, frames)
        counter = getattr(stack.env, "_frames", None)  # the env's frame counter (`FrameCache.draws`)
        for label, row, states in rows:
            controller = stack.new_controller(spec.replace(modules=row).controller_config(), memory)
            kept = MemoryParts.read_by(controller.config)  # the baseline's successes keep nothing
            walls, parts, deltas, outcomes = [], {"policy": [], "sct": [], "env": []}, [], []
            clock, draws0 = PhysicsClock(stack.env), getattr(counter, "draws", 0)
            for k in states:
                if len(walls) >= steps:
                    break
                ep = stack.episode(TASK, k, episode_seed(SUITE, TASK, k, 0), controller=controller)
                ep.start()
                while not ep.done:
                    t0 = time.perf_counter()
                    record = ep.step()
                    walls.append(time.perf_counter() - t0)
                    if record is None:
                        raise RuntimeError(ep.result.error)
                    for part in parts:
                        parts[part].append(record.timings[part])
                t0 = time.perf_counter()
                ep.memory_delta(kept)  # what an eval row merges (`eval_plan.kept_parts`)
                deltas.append(time.perf_counter() - t0)
                outcomes.append(ep.result.outcome)
            del stack.env._physics_steps  # the clock's wrapper: the next row times its own
            n = len(walls)
            out[label] = {"step_ms": 1e3 * (sum(walls) + sum(deltas)) / n, "floor_ms": clock.ms()}
            out[label] |= {f"{p}_ms": 1e3 * statistics.fmean(v) for p, v in parts.items()}
            out[label] |= {"memory_ms": 1e3 * sum(deltas) / n, "steps": n, "outcomes": outcomes}
            out[label]["frames_per_step"] = (getattr(counter, "draws", 0) - draws0) / n
    return out


def startup(tmp: Path) -> dict[str, float]:
    """`vla-sct eval` (tiny VLA, 1 episode of 30 steps, 1 worker): wall time minus episode time."""
    from sct_core.evaluation.results import ResultsStore

    out = tmp / "startup"
    argv = [sys.executable, "-m", "sct_core.cli", "eval", "--policy", "tinyvla", "--suite", SUITE]
    argv += ["--tasks", str(TASK), "--episodes-per-task", "1", "--max-steps", "30", "--modules", "none"]
    argv += ["--record", "none", "--workers", "1", "--out", str(out)]
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    episodes = sum(float(e["wall_time_s"]) for e in ResultsStore(out).read_episodes())
    return {"wall_s": wall, "episodes_s": episodes, "outside_s": wall - episodes}


def app_rates(tmp: Path, seconds: float) -> dict[str, float]:
    """Steps/s of the live app playing at full speed, without and with one headless Chromium."""
    bench = _load("app")
    bench.use_repo_paths()  # tests/ for the headless client; benchmarks/ off sys.path
    from headless import open_page

    from app.main import AppConfig, serve
    from sct_core.stack import RunSpec

    run = RunSpec(memory=tmp / "memory.npz", record_dir=tmp / "rec", warmup_episodes=2)
    out: dict = {"cameras": ",".join(run.env_cameras())}
    with serve(AppConfig(run=run, port=0)) as (session, url):
        session.warm_up()
        clock = PhysicsClock(session.stack.env)  # the loop thread steps this env
        steps, secs = bench.play_for(session, seconds)
        out["no browser"], out["no browser floor_ms"] = steps / secs, clock.ms()
        with open_page(url) as page:
            page.wait_for_timeout(1000)
            clock.spent.clear()
            steps, secs = bench.play_for(session, seconds)
        out["one Chromium client"], out["one Chromium client floor_ms"] = steps / secs, clock.ms()
    return out


def table(m: dict) -> list[tuple[str, str, str, str]]:
    """(figure, value, floor, ratio) rows. A per-step time's ratio is to the physics of the same
    steps where it has its own (env, eval), else to the floor row."""
    floor = m["floor_ms"]

    def row(label: str, ms: float, value: str, own: float | None = None) -> tuple[str, str, str, str]:
        ref = floor if own is None else own
        return label, value, f"{ref:.2f} ms" + ("" if own is None else " (same steps)"), f"{ms / ref:.2f}x"

    rows = [row("physics floor (mj_step x substeps)", floor, f"{floor:.2f} ms")]
    for k, v in m["env"].items():
        ms = 1e3 / v["steps_per_s"]
        rows.append(
            row(f"env, cameras {k}", ms, f"{v['steps_per_s']:.1f} steps/s ({ms:.2f} ms)", v["floor_ms"])
        )
    mc = m["model"]
    rows.append(row("tiny VLA model call", mc["call_ms"], f"{mc['call_ms']:.2f} ms"))
    per = mc["per_action_ms"]
    rows.append(row(f"  per action (chunk of {mc['open_loop_steps']})", per, f"{per:.2f} ms"))
    for size, ms in m["sct_ms"].items():
        rows.append(row(f"SCT step, {int(size) // 1000} k memory pairs", ms, f"{ms:.2f} ms"))
    ev = m["eval"]
    for name, v in ev.items():
        split = f"policy {v['policy_ms']:.1f} / SCT {v['sct_ms']:.1f} / env {v['env_ms']:.1f}"
        if "memory_ms" in v:
            split += f" / memory {v['memory_ms']:.1f}; {v['frames_per_step']:.2f} frames"
            split += f"; {v['outcomes'].count('success')}/{len(v['outcomes'])} success"
        rows.append(
            row(
                f"eval step, tiny VLA, modules {name}",
                v["step_ms"],
                f"{v['step_ms']:.2f} ms ({split})",
                v["floor_ms"],
            )
        )
    if "none" in ev and "all" in ev:
        extra = 100 * (ev["all"]["step_ms"] / ev["none"]["step_ms"] - 1)
        rows.append(("  modules all vs none, per step", f"{extra:+.1f} %", "", ""))
    if "startup" in m:
        s = m["startup"]
        rows.append(
            ("vla-sct eval outside episodes", f"{s['outside_s']:.1f} s (wall {s['wall_s']:.1f} s)", "", "")
        )
    if "app" in m:
        a, bare = m["app"], m["env"].get(m["app"]["cameras"])
        for k in ("no browser", "one Chromium client"):
            ms, own = 1e3 / a[k], a.get(f"{k} floor_ms")
            label, value = f"app, {k}", f"{a[k]:.1f} steps/s ({ms:.2f} ms)"
            rows.append(row(label, ms, value, own) if own else (label, value, "", ""))
            if bare and own:  # each against the physics of its own steps: the load cancels
                rel = (1e3 / bare["steps_per_s"] / bare["floor_ms"]) / (ms / own)
                rows.append((f"  {k} vs the bare env ({a['cameras']})", f"{rel:.2f}x", "", ""))
    return rows


def main() -> None:
    configure_process()  # before mujoco and numpy's BLAS are imported
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smoke run: few steps, short app runs")
    ap.add_argument("--out", type=Path, help="also write the figures as JSON here")
    ap.add_argument("--skip", nargs="*", default=[], choices=["startup", "app"], help="leave these out")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)  # as an eval worker on a shared 2-core host
    q = args.quick
    steps = 60 if q else 300
    from sct_core.provenance import describe, host_provenance

    m: dict = {"provenance": host_provenance()}  # of the checkout sct_core is imported from
    m["host"] = describe(m["provenance"])
    m["command"] = " ".join([Path(sys.executable).name, *sys.argv])
    m["pythonpath"] = os.environ.get("PYTHONPATH", "")
    m["load_before"] = os.getloadavg()[0]
    t0 = time.perf_counter()
    m["floor_ms"] = physics_floor(steps)
    m["env"] = env_rates(steps)
    m["model"] = model_call(10 if q else 50)
    m["sct_ms"] = sct_cost((1000, 20000), 30 if q else 150)
    m["eval"] = eval_steps(EVAL_ROWS if not q else EVAL_ROWS[:2], 40 if q else 200, 1000)
    with tempfile.TemporaryDirectory() as tmp:
        if "startup" not in args.skip:
            m["startup"] = startup(Path(tmp))
        if "app" not in args.skip:
            m["app"] = app_rates(Path(tmp), 4.0 if q else 15.0)
    m["seconds"] = time.perf_counter() - t0
    m["load_after"] = os.getloadavg()[0]
    rows = table(m)
    m["table"] = rows
    print(f"\n{m['host']}\n{m['command']}" + (f"; PYTHONPATH={m['pythonpath']}" if m["pythonpath"] else ""))
    print(f"load average {m['load_before']:.1f} before, {m['load_after']:.1f} after; {m['seconds']:.0f} s\n")
    print("| figure | value | physics floor | ratio to the floor |")
    print("|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    if args.out:
        from sct_core.atomic import atomic_write_text

        atomic_write_text(args.out, json.dumps(m, indent=1, default=str))


if __name__ == "__main__":
    main()
