"""The embedded MuJoCo tabletop benchmark: four LIBERO-like suites and a Panda-like arm."""

from sct_core.envs.tabletop.env import TabletopEnv
from sct_core.envs.tabletop.suites import SUITE_NAMES

__all__ = ["SUITE_NAMES", "TabletopEnv"]
