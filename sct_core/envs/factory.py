"""The env registry: every benchmark's name, constructor, suites and short suite names, in one place.

`make_env("embedded", "spatial")`, `make_env("libero", "spatial")` (short names resolve to
`libero_spatial`), `suites_for("libero")`, `canonical_suite("libero", "long")`. Constructors are
imported lazily so that naming LIBERO costs nothing until a LIBERO env is built.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field

from sct_core.envs.base import Env


@dataclass(frozen=True)
class EnvEntry:
    constructor: str  # "module:Class", imported on first use
    suites: tuple[str, ...]
    aliases: dict[str, str] = field(default_factory=dict)  # short name -> suite


ENVS: dict[str, EnvEntry] = {
    "embedded": EnvEntry("sct_core.envs.tabletop:TabletopEnv", ("spatial", "object", "goal", "long")),
    "libero": EnvEntry(
        "sct_core.envs.libero:LiberoEnv",
        ("libero_spatial", "libero_object", "libero_goal", "libero_10"),
        {"spatial": "libero_spatial", "object": "libero_object", "goal": "libero_goal", "long": "libero_10"},
    ),
}
ENV_NAMES = tuple(ENVS)


def env_entry(name: str) -> EnvEntry:
    if name not in ENVS:
        raise ValueError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES)}")
    return ENVS[name]


def suites_for(name: str) -> tuple[str, ...]:
    """The suites of env `name`, in the benchmark's order."""
    return env_entry(name).suites


def canonical_suite(name: str, suite: str) -> str:
    """`suite` as env `name` calls it (short names resolved); an unknown suite is an error."""
    entry = env_entry(name)
    resolved = entry.aliases.get(suite, suite)
    if resolved not in entry.suites:
        known = ", ".join([*entry.suites, *entry.aliases])
        raise ValueError(f"unknown suite {suite!r} for --env {name}; choose one of {known}")
    return resolved


def make_env(name: str, suite: str, **kwargs) -> Env:
    """Build env `name` on `suite` (keyword arguments go to its constructor)."""
    module, cls = env_entry(name).constructor.split(":")
    env = getattr(importlib.import_module(module), cls)(canonical_suite(name, suite), **kwargs)
    env.name = name
    return env
