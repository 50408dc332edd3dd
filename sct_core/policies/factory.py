"""`make_policy(name, action_spec, **kw)`: one place that turns a `--policy` choice into a `Policy`.

- `scripted`: the privileged stand-in; `preset="default"|"expert"` or `config=ScriptedPolicyConfig`.
- `openvla`: a local checkpoint (`checkpoint_dir`, `unnorm_key`, `device`, `dtype`, `center_crop`,
  `camera`), see `sct_core.policies.openvla`.
- `remote`: a server speaking OpenVLA's `POST /act` (`url`, `unnorm_key`, `timeout_s`, `retries`,
  `backoff_s`, `center_crop`, `camera`, `send_state`, `openvla_gripper`), see `remote`.

Keyword arguments a policy does not take are an error, except those set to None, which are dropped
so that a CLI can pass all of its policy flags (`url=None`, `checkpoint_dir=None`) unconditionally.
"""

from __future__ import annotations

from dataclasses import fields

from sct_core.envs.base import ActionSpec
from sct_core.policies.base import Policy

POLICY_NAMES = ("scripted", "openvla", "remote")
SCRIPTED_PRESETS = ("default", "expert")


def _accepted(name: str, kwargs: dict, accepted: set[str], required: tuple[str, ...] = ()) -> dict:
    kw = {k: v for k, v in kwargs.items() if k in accepted or v is not None}
    unknown = sorted(set(kw) - accepted)
    if unknown:
        raise ValueError(
            f"make_policy({name!r}): unknown argument(s) {', '.join(unknown)}; "
            f"accepted: {', '.join(sorted(accepted))}"
        )
    missing = [k for k in required if kw.get(k) is None]
    if missing:
        raise ValueError(f"make_policy({name!r}) needs {', '.join(f'{k}=...' for k in missing)}")
    return kw


def make_policy(name: str, action_spec: ActionSpec, **kwargs) -> Policy:
    """Build the policy called `name` (one of `POLICY_NAMES`) for an env with `action_spec`."""
    if name == "scripted":
        from sct_core.policies.scripted import ScriptedPolicy, ScriptedPolicyConfig

        kw = _accepted(name, kwargs, {"preset", "config"})
        config = kw.get("config")
        if config is None:
            preset = kw.get("preset") or "default"
            if preset not in SCRIPTED_PRESETS:
                raise ValueError(f"preset must be one of {', '.join(SCRIPTED_PRESETS)}, got {preset!r}")
            config = getattr(ScriptedPolicyConfig, preset)()
        return ScriptedPolicy(action_spec, config)
    if name == "openvla":
        from sct_core.policies.openvla import OpenVLAPolicy, OpenVLAPolicyConfig

        accepted = {f.name for f in fields(OpenVLAPolicyConfig)}
        return OpenVLAPolicy(**_accepted(name, kwargs, accepted, ("checkpoint_dir",)))
    if name == "remote":
        from sct_core.policies.remote import RemotePolicy, RemotePolicyConfig

        accepted = {f.name for f in fields(RemotePolicyConfig)}
        return RemotePolicy(action_spec=action_spec, **_accepted(name, kwargs, accepted, ("url",)))
    raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
