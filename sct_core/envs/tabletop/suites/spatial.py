"""`spatial`: the same objects (two identical black bowls, a plate, a cookie box, a ramekin) in
different layouts; the instruction picks the bowl by where it is (LIBERO-Spatial)."""

from sct_core.envs.tabletop.objects import ObjectSpec
from sct_core.envs.tabletop.suites.base import BOWL, PLATE, Placement, SuiteDef, TaskDef, sg

OBJECTS = (
    ObjectSpec("bowl_1", label="black bowl", **BOWL),
    ObjectSpec("bowl_2", label="black bowl", **BOWL),
    PLATE,
    ObjectSpec("cookie_box", "box", (0.05, 0.07, 0.02), (0.8, 0.55, 0.25, 1.0), 0.3, "cookie box"),
    ObjectSpec("ramekin", "cylinder", (0.035, 0.035, 0.02), (0.95, 0.95, 0.95, 1.0), 0.2, "ramekin"),
)

# (where the target bowl is, layout as name -> (x, y) or (x, y, "on-name"))
_LAYOUTS = [
    (
        "next to the plate",
        {
            "plate": (-0.05, 0.0),
            "bowl_1": (-0.05, -0.15),
            "bowl_2": (-0.2, 0.22),
            "cookie_box": (0.05, 0.2),
            "ramekin": (-0.22, -0.25),
        },
    ),
    (
        "on the left",
        {
            "bowl_1": (-0.1, -0.25),
            "bowl_2": (-0.1, 0.25),
            "plate": (0.0, 0.0),
            "cookie_box": (-0.22, 0.05),
            "ramekin": (0.06, 0.18),
        },
    ),
    (
        "between the plate and the ramekin",
        {
            "plate": (-0.05, 0.18),
            "ramekin": (-0.05, -0.18),
            "bowl_1": (-0.05, 0.0),
            "bowl_2": (-0.23, -0.05),
            "cookie_box": (0.06, -0.2),
        },
    ),
    (
        "on the cookie box",
        {
            "cookie_box": (-0.1, -0.15),
            "bowl_1": (-0.1, -0.15, "cookie_box"),
            "bowl_2": (0.02, 0.22),
            "plate": (-0.12, 0.12),
            "ramekin": (0.05, -0.02),
        },
    ),
    (
        "in front of the ramekin",
        {
            "ramekin": (-0.2, 0.15),
            "bowl_1": (-0.04, 0.15),
            "bowl_2": (-0.2, -0.2),
            "plate": (-0.02, -0.1),
            "cookie_box": (0.06, 0.28),
        },
    ),
    (
        "at the back of the table",
        {
            "bowl_1": (-0.21, 0.0),
            "bowl_2": (0.02, 0.12),
            "plate": (-0.04, -0.14),
            "cookie_box": (0.05, -0.3),
            "ramekin": (-0.2, 0.2),
        },
    ),
    (
        "next to the cookie box",
        {
            "cookie_box": (0.0, 0.2),
            "bowl_1": (0.0, 0.04),
            "plate": (-0.12, -0.18),
            "bowl_2": (-0.25, 0.1),
            "ramekin": (0.05, -0.1),
        },
    ),
    (
        "on the right",
        {
            "bowl_1": (-0.08, 0.24),
            "bowl_2": (-0.08, -0.24),
            "plate": (-0.02, 0.02),
            "cookie_box": (-0.24, 0.0),
            "ramekin": (0.07, -0.12),
        },
    ),
]


def _placements(layout: dict) -> tuple[Placement, ...]:
    return tuple(Placement(n, v[0], v[1], on=v[2] if len(v) > 2 else "") for n, v in layout.items())


SUITE = SuiteDef(
    name="spatial",
    objects=OBJECTS,
    max_steps=220,
    tasks=tuple(
        TaskDef(
            name=f"bowl_{where.replace(' ', '_')}",
            instruction=f"pick up the black bowl {where} and place it on the plate",
            subgoals=(sg("on", "bowl_1", "plate"),),
            layout=_placements(layout),
        )
        for where, layout in _LAYOUTS
    ),
)
