"""What an episode holds in memory with SCT's feature v on demand against v at every step.

    MUJOCO_GL=egl .venv/bin/python benchmarks/lazy_features_memory.py

The tiny VLA, modules none, `--record none`, embedded `spatial` task 0: a failed episode (state 7,
220 steps at its seed with one torch thread) and a successful one (state 0). For each, run with
the stack's extractor (v on demand) and with one that computes v at every step (as before): the
bytes `tracemalloc` sees held with the finished episode alive, before and after its memory delta,
the v still pending after the run, the frames drawn into its records, and what one observation
(the trail's handle holds one per step until its v is read) pickles to without its images.
"""

from __future__ import annotations

import dataclasses
import gc
import pickle
import tracemalloc

from sct_core.process_env import configure_process


class EveryStep:
    """The extractor without `at_hand`: v computed at every step, as before v on demand."""

    def __init__(self, inner) -> None:
        self.inner, self.dim = inner, inner.dim

    def __call__(self, obs):
        return self.inner(obs)


def main() -> None:
    configure_process()
    import torch

    torch.set_num_threads(1)  # as an eval worker (and the state-7 failure is at one thread)
    from sct_core.controller import SCTController
    from sct_core.memory import ExperienceMemory
    from sct_core.policies.spec import PolicySpec
    from sct_core.records import episode_seed
    from sct_core.runner import Episode
    from sct_core.stack import RunSpec, build_stack

    spec = RunSpec(suite="spatial", record="none", policy=PolicySpec(name="tinyvla"), modules="none")
    with build_stack(spec) as stack:
        for init in (7, 0):
            for mode in ("every step", "on demand"):
                features = EveryStep(stack.features) if mode == "every step" else stack.features
                controller = SCTController(
                    spec.controller_config(), ExperienceMemory(), features, stack.env.action_spec
                )
                gc.collect()
                tracemalloc.start()
                ep = Episode(
                    stack.env, stack.policy, controller, 0, init, episode_seed("spatial", 0, init, 0)
                )
                result = ep.run()
                gc.collect()
                held, _ = tracemalloc.get_traced_memory()
                pending = sum(not f.computed for f in ep._trail.features)
                frames = sum(i.nbytes for r in ep.records for i in r.images._epoch.cache.values())
                delta = ep.memory_delta()
                gc.collect()
                held_after, _ = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                obs_bytes = len(pickle.dumps(dataclasses.replace(ep.obs, images={})))
                print(
                    f"state {init}, v {mode}: {result.outcome} in {result.steps} steps; held "
                    f"{held / 2**20:.1f} MiB ({held / result.steps / 1024:.0f} KiB/step), "
                    f"{held_after / 2**20:.1f} MiB after the memory delta; v pending after the run "
                    f"{pending}; frames drawn into the records {frames / 2**20:.1f} MiB; one observation "
                    f"without images {obs_bytes} B",
                    flush=True,
                )
                del ep, controller, delta


if __name__ == "__main__":
    main()
