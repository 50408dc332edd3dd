"""`object`: eight different grocery items and a basket; each task names one item to put in the
basket; the items swap places from task to task (LIBERO-Object)."""

import numpy as np

from sct_core.envs.tabletop.objects import ObjectSpec
from sct_core.envs.tabletop.suites.base import Placement, SuiteDef, TaskDef, sg

ITEMS = (
    ObjectSpec(
        "alphabet_soup", "cylinder", (0.025, 0.025, 0.035), (0.8, 0.15, 0.1, 1.0), 0.15, "alphabet soup"
    ),
    ObjectSpec("cream_cheese", "box", (0.035, 0.022, 0.018), (0.2, 0.4, 0.85, 1.0), 0.1, "cream cheese"),
    ObjectSpec(
        "tomato_sauce", "cylinder", (0.022, 0.022, 0.04), (0.6, 0.05, 0.05, 1.0), 0.15, "tomato sauce"
    ),
    ObjectSpec("ketchup", "box", (0.022, 0.028, 0.05), (0.85, 0.1, 0.08, 1.0), 0.15, "ketchup"),
    ObjectSpec("milk", "box", (0.025, 0.025, 0.05), (0.95, 0.95, 0.97, 1.0), 0.15, "milk"),
    ObjectSpec("butter", "box", (0.04, 0.02, 0.013), (0.95, 0.85, 0.3, 1.0), 0.08, "butter"),
    ObjectSpec("orange_juice", "box", (0.025, 0.025, 0.05), (0.98, 0.55, 0.1, 1.0), 0.15, "orange juice"),
    ObjectSpec("bbq_sauce", "cylinder", (0.022, 0.022, 0.045), (0.35, 0.18, 0.08, 1.0), 0.15, "bbq sauce"),
)
BASKET = ObjectSpec("basket", "basket", (0.08, 0.08, 0.04), (0.55, 0.42, 0.25, 1.0), 0.8, "basket")
# A 3x3 grid of item slots on the left and front of the table; the basket sits on the right.
SLOTS = [(x, y) for x in (-0.22, -0.08, 0.06) for y in (-0.28, -0.14, 0.0)]


def _layout(task: int) -> tuple[Placement, ...]:
    order = np.random.default_rng(1000 + task).permutation(len(SLOTS))
    items = tuple(Placement(o.name, *SLOTS[s]) for o, s in zip(ITEMS, order[: len(ITEMS)], strict=True))
    return (*items, Placement("basket", -0.08, 0.22))


SUITE = SuiteDef(
    name="object",
    objects=(*ITEMS, BASKET),
    max_steps=280,
    tasks=tuple(
        TaskDef(
            name=f"{item.name}_in_basket",
            instruction=f"pick up the {item.label} and place it in the basket",
            subgoals=(sg("in", item.name, "basket"),),
            layout=_layout(i),
        )
        for i, item in enumerate(ITEMS)
    ),
)
