"""`goal`: one layout (cabinet with a drawer, basket, plate, bowl, red cube, blue block, green
zone) and different goals, including a push and the articulated drawer (LIBERO-Goal)."""

from sct_core.envs.tabletop.objects import ObjectSpec
from sct_core.envs.tabletop.suites.base import BOWL, PLATE, Placement, SuiteDef, TaskDef, sg

OBJECTS = (
    ObjectSpec("cabinet", "cabinet", (0.09, 0.11, 0.07), (0.62, 0.45, 0.3, 1.0), 1.0, "cabinet"),
    ObjectSpec("basket", "basket", (0.07, 0.07, 0.035), (0.55, 0.42, 0.25, 1.0), 0.8, "basket"),
    PLATE,
    ObjectSpec("bowl", label="black bowl", **BOWL),
    ObjectSpec("red_cube", "box", (0.02, 0.02, 0.02), (0.85, 0.1, 0.1, 1.0), 0.1, "red cube"),
    ObjectSpec("blue_block", "box", (0.025, 0.025, 0.025), (0.15, 0.3, 0.85, 1.0), 0.2, "blue block"),
    ObjectSpec("zone", "zone", (0.06, 0.06, 0.0008), (0.2, 0.75, 0.3, 1.0), 1.0, "green zone"),
)
LAYOUT = (
    Placement("cabinet", -0.2, 0.3),
    Placement("basket", -0.2, -0.27),
    Placement("plate", -0.03, 0.02),
    Placement("bowl", -0.2, 0.04),
    Placement("red_cube", 0.04, -0.18),
    Placement("blue_block", 0.1, 0.14),
    Placement("zone", 0.1, -0.04),
)
DRAWER_START = 0.05  # the drawer starts ajar so that both "open" and "close" are tasks

# name -> (instruction, subgoal)
GOALS = {
    "open_drawer": ("open the drawer of the cabinet", sg("open", "cabinet")),
    "close_drawer": ("close the drawer of the cabinet", sg("close", "cabinet")),
    "bowl_on_plate": ("put the bowl on the plate", sg("on", "bowl", "plate")),
    "cube_in_basket": ("put the red cube in the basket", sg("in", "red_cube", "basket")),
    "push_block": ("push the blue block to the green zone", sg("at", "blue_block", "zone")),
    "bowl_on_cabinet": ("put the bowl on top of the cabinet", sg("on", "bowl", "cabinet")),
    "cube_on_plate": ("put the red cube on the plate", sg("on", "red_cube", "plate")),
    "bowl_in_basket": ("put the bowl in the basket", sg("in", "bowl", "basket")),
}

SUITE = SuiteDef(
    name="goal",
    objects=OBJECTS,
    max_steps=300,
    tasks=tuple(
        TaskDef(name=name, instruction=text, subgoals=(goal,), layout=LAYOUT, drawer=DRAWER_START)
        for name, (text, goal) in GOALS.items()
    ),
)
