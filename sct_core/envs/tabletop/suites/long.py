"""`long`: two sub-goals in sequence in the goal suite's scene (LIBERO-Long / LIBERO-10)."""

from sct_core.envs.tabletop.suites.base import SuiteDef, TaskDef
from sct_core.envs.tabletop.suites.goal import DRAWER_START, GOALS, LAYOUT, OBJECTS

PAIRS = (
    ("open_drawer", "bowl_on_plate"),
    ("cube_in_basket", "push_block"),
    ("bowl_on_plate", "cube_in_basket"),
    ("push_block", "close_drawer"),
    ("bowl_on_cabinet", "cube_on_plate"),
    ("close_drawer", "bowl_in_basket"),
)

SUITE = SuiteDef(
    name="long",
    objects=OBJECTS,
    max_steps=520,
    tasks=tuple(
        TaskDef(
            name=f"{a}_then_{b}",
            instruction=f"{GOALS[a][0]} and {GOALS[b][0]}",
            subgoals=(GOALS[a][1], GOALS[b][1]),
            layout=LAYOUT,
            drawer=DRAWER_START,
            jitter=0.02,
        )
        for a, b in PAIRS
    ),
)
