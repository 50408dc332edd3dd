"""Goal predicates from geometry and contacts, as pure functions of axis-aligned boxes.

An object is summarised by its world axis-aligned bounding box (centre c, half extents h) computed
from its collision geoms; `body_box` does that from MjData. The thresholds mirror LIBERO's BDDL
checks: On needs contact and the object resting above the target's top, In needs the object's
centre inside the container's walls and below its rim, Open/Close read the articulation's joint.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sct_core.envs.tabletop.objects import DRAWER_TRAVEL

PREDICATES = ("on", "in", "at", "open", "close")
OPEN_AT = 0.6 * DRAWER_TRAVEL  # a drawer counts as open beyond this slide (m)
CLOSED_AT = 0.01  # ... and as closed below this
Z_TOL = 0.015  # slack between an object's bottom and the surface it rests on (m)


@dataclass(frozen=True)
class Box:
    centre: np.ndarray  # (3,)
    half: np.ndarray  # (3,)

    @property
    def bottom(self) -> float:
        return float(self.centre[2] - self.half[2])

    @property
    def top(self) -> float:
        return float(self.centre[2] + self.half[2])


def on(obj: Box, target: Box, touching: bool) -> bool:
    """On(obj, target): touching, centre over the target's footprint, bottom at or above its top."""
    over = np.all(np.abs(obj.centre[:2] - target.centre[:2]) <= target.half[:2])
    return bool(touching and over and obj.bottom >= target.top - Z_TOL)


def inside(obj: Box, container: Box, wall: float = 0.01) -> bool:
    """In(obj, container): centre within the inner walls, centre below the rim, above the floor."""
    within = np.all(np.abs(obj.centre[:2] - container.centre[:2]) <= container.half[:2] - wall)
    return bool(within and container.bottom - Z_TOL <= obj.bottom and obj.centre[2] <= container.top)


def at(obj: Box, region: Box, table_z: float) -> bool:
    """At(obj, region): centre over the region's footprint and resting on the table."""
    over = np.all(np.abs(obj.centre[:2] - region.centre[:2]) <= region.half[:2])
    return bool(over and obj.bottom <= table_z + Z_TOL)


def is_open(joint: float) -> bool:
    return joint >= OPEN_AT


def is_closed(joint: float) -> bool:
    return joint <= CLOSED_AT


def body_geoms(model: mujoco.MjModel, body: int) -> np.ndarray:
    """The body's own geoms that collide (all of them if none collide, e.g. a painted zone)."""
    ids = np.flatnonzero(model.geom_bodyid == body)
    solid = ids[(model.geom_contype[ids] | model.geom_conaffinity[ids]) != 0]
    return solid if solid.size else ids


def body_box(model: mujoco.MjModel, data: mujoco.MjData, geoms: np.ndarray) -> Box:
    """World axis-aligned bounding box of the given geoms (from `geom_aabb`, exact for boxes)."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for g in geoms:
        rot = data.geom_xmat[g].reshape(3, 3)
        c = data.geom_xpos[g] + rot @ model.geom_aabb[g, :3]
        h = np.abs(rot) @ model.geom_aabb[g, 3:]
        lo, hi = np.minimum(lo, c - h), np.maximum(hi, c + h)
    return Box((lo + hi) / 2.0, (hi - lo) / 2.0)


def touching(model: mujoco.MjModel, data: mujoco.MjData, body_a: int, body_b: int) -> bool:
    """Whether any active contact joins a geom of body_a and a geom of body_b."""
    n = data.ncon
    if n == 0:
        return False
    b1 = model.geom_bodyid[data.contact.geom1[:n]]
    b2 = model.geom_bodyid[data.contact.geom2[:n]]
    return bool(np.any(((b1 == body_a) & (b2 == body_b)) | ((b1 == body_b) & (b2 == body_a))))
