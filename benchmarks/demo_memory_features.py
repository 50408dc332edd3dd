"""Why `--memory-demos` replays the demos instead of reading their frames, in numbers.

For the demos of one task of a `vla-sct collect` folder, per step, the distance ||v_a - v_b|| between
  (a) v of the replayed state from the run's own render (what `sct_core.demo_memory` stores, equal
      bit for bit to what the runner stores: tests/test_demo_memory.py) and
  (b) v of the dataset's decoded frame (64x64, the bicubic resize of the 224 render, through the
      video codec),
for the default features (`ImageFeatures`, `--policy scripted`) and for the tiny VLA's own
(`--policy tinyvla`: pooled backbone features, which is what an eval with that policy stores);
for scale, the distance between consecutive steps of the same demos (a); and how far the closed-
loop expert run live with float64 actions drifts from its float32-stored demo (v and actions).

    python benchmarks/demo_memory_features.py --demos /tmp/demos25/spatial --task 0
"""

from __future__ import annotations

import argparse
from types import SimpleNamespace

import numpy as np

from sct_core.config import SCTConfig, with_modules
from sct_core.data.dataset import load_demos
from sct_core.demo_memory import TrailRule, build_demo_memory, demo_folders
from sct_core.policies.spec import PolicySpec
from sct_core.records import episode_seed
from sct_core.runner import Episode
from sct_core.stack import RunSpec, build_stack


def _q(x: np.ndarray) -> str:
    return f"median {np.median(x):.4f}, 90 % {np.quantile(x, 0.9):.4f}, max {x.max():.4f}"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demos", required=True)
    ap.add_argument("--task", type=int, default=0)
    args = ap.parse_args()
    (folder,) = demo_folders([args.demos])
    suite, key = folder.suite, f"{folder.suite}/{args.task}"
    demos = load_demos(folder.path, progress=False)
    frames = demos.images["agentview"][demos.task_index == args.task]
    print(f"{folder.path}: task {args.task}, {len(frames)} frames of {frames.shape[1]}x{frames.shape[2]}")
    rule = TrailRule.of(SCTConfig())
    for policy in ("scripted", "tinyvla"):
        spec = RunSpec(
            suite=suite,
            modules="none",
            record="none",
            policy=PolicySpec(name=policy, preset="expert" if policy == "scripted" else "default"),
        )
        with build_stack(spec) as stack:
            tasks = [t for t in stack.tasks() if t.task_id == args.task]
            memory, _ = build_demo_memory([folder], lambda s, t=tasks: (stack.env, stack.features, t), rule)
            live = memory.features(key)
            stored = np.stack([stack.features(SimpleNamespace(images={"agentview": f})) for f in frames])
            lengths = [len(e.actions) for e in folder.episodes([args.task])]
            ends = np.cumsum(lengths)[:-1]
            consecutive = np.delete(np.linalg.norm(np.diff(live, axis=0), axis=1), ends - 1)
            print(f"{policy} (v of size {live.shape[1]}, run renders {spec.image_size}):")
            print(f"  stored frame vs replayed render: {_q(np.linalg.norm(live - stored, axis=1))}")
            print(f"  consecutive steps (replayed):    {_q(consecutive)}")
            if policy != "scripted":
                continue
            ref = []
            for e in folder.episodes([args.task]):
                controller = stack.new_controller(with_modules(SCTConfig(), "none"))
                seed = episode_seed(suite, args.task, e.init_state, 0)
                ep = Episode(
                    stack.env, stack.policy, controller, args.task, e.init_state, seed, "first-success"
                )
                ep.run()
                ref.append(ep.memory_delta())
            same = [r for r, n in zip(ref, lengths, strict=True) if r.num_steps(key) == n]
            print(f"  expert live (float64 actions): {len(same)}/{len(ref)} demos of the same length")
            if same:
                at = np.cumsum([0, *lengths])
                idx = [i for i, (r, n) in enumerate(zip(ref, lengths, strict=True)) if r.num_steps(key) == n]
                dv = np.concatenate(
                    [np.linalg.norm(ref[i].features(key) - live[at[i] : at[i + 1]], axis=1) for i in idx]
                )
                acts = memory.actions(key)
                da = np.concatenate(
                    [np.abs(ref[i].actions(key) - acts[at[i] : at[i + 1]]).max(axis=1) for i in idx]
                )
                print(f"    v drift: {_q(dv)}; action drift (max over dims): {_q(da)}")


if __name__ == "__main__":
    main()
