"""Declarative task and suite definitions: objects, nominal layouts, goals and step limits."""

from __future__ import annotations

from dataclasses import dataclass

from sct_core.envs.base import Subgoal
from sct_core.envs.tabletop.objects import ObjectSpec
from sct_core.envs.tabletop.predicates import PREDICATES


@dataclass(frozen=True)
class Placement:
    """Nominal pose of one object: table xy and yaw, or resting on top of another object."""

    name: str
    x: float
    y: float
    yaw: float = 0.0
    on: str = ""  # stack on this object's top instead of the table


@dataclass(frozen=True)
class TaskDef:
    name: str
    instruction: str
    subgoals: tuple[Subgoal, ...]
    layout: tuple[Placement, ...]
    drawer: float = 0.0  # initial drawer slide (m)
    jitter: float = 0.015  # half-width of the uniform xy layout noise per init state (m)
    yaw_jitter: float = 0.15  # ... and of the yaw noise (rad) for boxes


@dataclass(frozen=True)
class SuiteDef:
    name: str
    objects: tuple[ObjectSpec, ...]
    tasks: tuple[TaskDef, ...]
    max_steps: int
    num_init_states: int = 50

    def __post_init__(self) -> None:
        names = {o.name for o in self.objects}
        for t in self.tasks:
            placed = {p.name for p in t.layout}
            missing = sorted({o.name for o in self.objects} - placed)
            if missing:
                raise ValueError(f"suite {self.name!r} task {t.name!r}: no placement for {missing}")
            for p in t.layout:
                if p.name not in names or (p.on and p.on not in names):
                    raise ValueError(f"suite {self.name!r} task {t.name!r}: unknown object in {p}")
            for g in t.subgoals:
                if g.predicate not in PREDICATES or not set(g.args) <= names:
                    raise ValueError(f"suite {self.name!r} task {t.name!r}: bad subgoal {g}")


def sg(predicate: str, *args: str) -> Subgoal:
    return Subgoal(predicate, tuple(args))


# Objects shared by several suites.
BOWL = dict(kind="bowl", size=(0.03, 0.03, 0.022), rgba=(0.06, 0.06, 0.06, 1.0), mass=0.15)
PLATE = ObjectSpec("plate", "plate", (0.07, 0.07, 0.006), (0.93, 0.93, 0.9, 1.0), 0.4, "plate")
