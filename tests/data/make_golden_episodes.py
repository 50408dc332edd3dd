# Generated tests/data/golden_episodes.npz at commit ca35807 (before the run-spec/stack refactor, #10),
# with the code path of that commit. Kept as the record of how the reference was made; it uses
# that commit's API (sct_core.envs.base.make_env, SCTController directly), so run it there.
import os

os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np

from sct_core.config import SCTConfig, with_modules
from sct_core.controller import SCTController
from sct_core.envs.base import make_env
from sct_core.features import features_for
from sct_core.memory import ExperienceMemory
from sct_core.policies.factory import make_policy
from sct_core.runner import Episode, episode_seed, run_episode_delta

out = {}
for suite, task, init, protocol in [
    ("spatial", 1, 0, "self-stop"),
    ("object", 2, 3, "first-success"),
    ("goal", 0, 1, "self-stop"),
]:
    env = make_env("embedded", suite, cameras=("agentview",))
    pol = make_policy("scripted", env.action_spec)
    cfg = SCTConfig()
    mem = ExperienceMemory()
    bare = SCTController(
        with_modules(cfg, "none"), ExperienceMemory(), features_for(pol, cfg), env.action_spec
    )
    for s in (49, 48, 47):
        r, d = run_episode_delta(env, pol, bare, task, s, episode_seed(suite, task, s, 0))
        if r.outcome == "success":
            mem.merge(d)
    for modules in ("none", "all"):
        ctl = SCTController(with_modules(cfg, modules), mem, features_for(pol, cfg), env.action_spec)
        ep = Episode(env, pol, ctl, task, init, episode_seed(suite, task, init, 0), protocol)
        res = ep.run()
        k = f"{suite}_{modules}"
        out[k + "_final"] = np.stack([r.final_action for r in ep.records])
        out[k + "_eef"] = np.stack([r.eef_pos for r in ep.records])
        out[k + "_outcome"] = np.array(
            [res.outcome, str(res.steps), str(res.perturbed_steps), str(res.self_stopped)]
        )
        print(k, res.outcome, res.steps, res.perturbed_steps, res.self_stopped, res.gate_activated)
    env.close()
np.savez_compressed("tests/data/golden_episodes.npz", **out)
