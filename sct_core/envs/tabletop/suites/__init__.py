"""The four suites of the embedded benchmark, mirroring LIBERO's."""

from __future__ import annotations

from sct_core.envs.factory import suites_for
from sct_core.envs.tabletop.suites.base import Placement, SuiteDef, TaskDef

SUITE_NAMES = suites_for("embedded")  # the registry holds the one list


def get_suite(name: str) -> SuiteDef:
    if name not in SUITE_NAMES:
        raise ValueError(f"unknown suite {name!r}; choose one of {', '.join(SUITE_NAMES)}")
    import importlib

    return importlib.import_module(f"sct_core.envs.tabletop.suites.{name}").SUITE


__all__ = ["SUITE_NAMES", "Placement", "SuiteDef", "TaskDef", "get_suite"]
