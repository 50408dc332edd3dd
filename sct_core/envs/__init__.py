"""Environments behind the `Env` protocol: the embedded tabletop benchmark and LIBERO."""

from sct_core.envs.base import ActionSpec, Env, Observation, TaskSpec, make_env

__all__ = ["ActionSpec", "Env", "Observation", "TaskSpec", "make_env"]
