"""The `Env` protocol shared by the embedded tabletop benchmark and the LIBERO adapter.

Conventions (LIBERO / robosuite OSC_POSE): a 7-D action (dx, dy, dz, drx, dry, drz, gripper), the
first six in [-1, 1] scaled by `ActionSpec.pos_scale` (metres) and `rot_scale` (radians, axis-angle)
per control step, gripper -1 = open, +1 = close. Quaternions are wxyz as in MuJoCo. Images are
upright uint8 HxWx3.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import mujoco

ACTION_DIM = 7


@dataclass(frozen=True)
class Subgoal:
    """One goal predicate of a task, in a form a planner can read: `("on", "bowl_1", "plate")`,
    `("in", "cube", "basket")`, `("open", "drawer")`, `("at", "box", "zone")`, ..."""

    predicate: str
    args: tuple[str, ...]


@dataclass(frozen=True)
class TaskSpec:
    suite: str
    task_id: int
    name: str
    instruction: str
    max_steps: int
    num_init_states: int
    subgoals: tuple[Subgoal, ...] = ()


@dataclass(frozen=True)
class ActionSpec:
    low: np.ndarray  # (7,)
    high: np.ndarray  # (7,)
    pos_scale: float  # metres per unit action per control step
    rot_scale: float  # radians per unit action per control step
    control_dt: float  # seconds per control step


@dataclass
class Observation:
    """What a policy sees after a reset or a step. `privileged` holds simulator state that only the
    scripted stand-in policy may read (object poses as `{name}_pos` (3,), `{name}_quat` (4,) wxyz,
    and task-specific entries such as handle positions)."""

    images: dict[str, np.ndarray]
    eef_pos: np.ndarray  # (3,) world frame, metres
    eef_quat: np.ndarray  # (4,) wxyz
    gripper: float  # opening in [0, 1]: 1 fully open, 0 closed
    instruction: str
    step: int
    sim_time: float
    privileged: dict[str, np.ndarray] = field(default_factory=dict)


@runtime_checkable
class Env(Protocol):
    """One benchmark suite. `reset` picks a task and one of its stored initial states."""

    suite: str
    camera_names: tuple[str, ...]
    action_spec: ActionSpec

    def tasks(self) -> list[TaskSpec]: ...

    def reset(self, task_id: int, init_state: int) -> Observation: ...

    def step(self, action: np.ndarray) -> Observation: ...

    def goal_holds(self) -> bool: ...

    def render(self, camera: str) -> np.ndarray: ...

    @property
    def model(self) -> mujoco.MjModel: ...

    @property
    def data(self) -> mujoco.MjData: ...

    @property
    def clipped_actions(self) -> int: ...

    def close(self) -> None: ...


ENV_NAMES = ("embedded", "libero")


def make_env(name: str, suite: str, **kwargs) -> Env:
    """Factory: `make_env("embedded", "spatial")` or `make_env("libero", "libero_spatial")`."""
    if name == "embedded":
        from sct_core.envs.tabletop import TabletopEnv

        return TabletopEnv(suite, **kwargs)
    if name == "libero":
        from sct_core.envs.libero import LiberoEnv

        return LiberoEnv(suite, **kwargs)
    raise ValueError(f"unknown env {name!r}; choose one of {', '.join(ENV_NAMES)}")


def validate_action(action: np.ndarray) -> np.ndarray:
    """Shape and finiteness check every env applies on entry (clipping is the env's job)."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (ACTION_DIM,):
        raise ValueError(f"action must have shape ({ACTION_DIM},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return a
