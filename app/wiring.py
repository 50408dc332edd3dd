"""Builds the real parts the app runs on: env, policy, controller, memory file and recorder.

Kept apart from the session so the session only sequences episodes; every import of another
helper's module happens here.
"""

from __future__ import annotations

import os
from pathlib import Path

from sct_core.config import SCTConfig
from sct_core.controller import SCTController
from sct_core.envs.base import Env, make_env
from sct_core.features import ImageFeatures, PolicyFeatures
from sct_core.memory import ExperienceMemory
from sct_core.policies.base import Policy
from sct_core.policies.factory import make_policy

EMBEDDED_SUITES = ("spatial", "object", "goal", "long")
LIBERO_SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


def suites_for(env_name: str) -> tuple[str, ...]:
    if env_name == "embedded":
        return EMBEDDED_SUITES
    if env_name == "libero":
        return LIBERO_SUITES
    raise ValueError(f"env must be 'embedded' or 'libero', got {env_name!r}")


def default_memory_path(env_name: str, suite: str) -> Path:
    """`~/.cache/vla-sct/memory-<env>-<suite>.npz` (XDG_CACHE_HOME respected)."""
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return cache / "vla-sct" / f"memory-{env_name}-{suite}.npz"


def build_env(env_name: str, suite: str) -> Env:
    # One camera is enough for the page, the features and the termination match (and twice as fast).
    kwargs = {"cameras": ("agentview",)} if env_name == "embedded" else {}
    return make_env(env_name, suite, **kwargs)


def build_policy(name: str, env: Env, env_name: str = "embedded", **kwargs) -> Policy:
    """`--policy scripted|openvla|remote` through the shared factory; None-valued options are
    dropped there, so every flag can be passed unconditionally."""
    return make_policy(name, env.action_spec, env=env_name, **kwargs)


def build_controller(cfg: SCTConfig, memory: ExperienceMemory, env: Env, policy: Policy) -> SCTController:
    fallback = ImageFeatures(cfg.feature_camera, cfg.feature_size, cfg.feature_grayscale)
    return SCTController(cfg, memory, PolicyFeatures(policy, fallback), env.action_spec)


def load_memory(path: Path) -> tuple[ExperienceMemory, str]:
    """The memory saved at `path`, or an empty one (with a note saying why) when there is none."""
    if not path.exists():
        return ExperienceMemory(), f"no memory file at {path} yet"
    return ExperienceMemory.load(path), f"loaded {path}"


def build_recorder(mode: str, directory: Path, codec: str = "av1"):
    """The Rerun recorder observer, or None for `--record none`."""
    if mode == "none":
        return None
    from sct_core.recording import EpisodeRecorder

    return EpisodeRecorder(directory=directory, mode=mode, image_codec=codec)
