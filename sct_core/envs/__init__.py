"""Benchmarks behind the `Env` protocol; `make_env` builds one by registry name."""

from sct_core.envs.base import ActionSpec, Env, Observation, SceneInfo, TaskSpec
from sct_core.envs.factory import make_env

__all__ = ["ActionSpec", "Env", "Observation", "SceneInfo", "TaskSpec", "make_env"]
