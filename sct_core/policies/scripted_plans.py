"""Motion plans of the scripted stand-in policy: one list of `Move`s per goal predicate.

Targets are functions of the current observation, so every move tracks the objects as they move
(closed loop on privileged state); see `sct_core.policies.scripted` for the observation contract.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sct_core.envs.base import Observation, Subgoal

OPEN, CLOSE = -1.0, 1.0
LIFT = 0.25  # carry height above the table (m)
HOVER = 0.10  # approach height above a grasp point (m)
PAD_CLEARANCE = 0.024  # lowest grasp point above the table (finger pads stay off it)
TOP_REACH = 0.03  # the hand reaches at most this far below an object's top


@dataclass
class Move:
    """Servo the gripper site to `target(obs)` with the gripper at `grip`."""

    name: str
    target: Callable[[Observation], np.ndarray]
    grip: float
    tol: float = 0.008
    min_steps: int = 0  # stay at least this long (gripper closing / opening)
    max_steps: int = 60  # give up on this move after this many steps
    speed: float = 1.0  # largest |action| per axis
    holding: str = ""  # object that must stay in the hand during this move
    check_lift: str = ""  # after this move the object must have risen, else retry
    done: Callable[[Observation], bool] | None = None  # extra completion test


def _p(obs: Observation, key: str) -> np.ndarray:
    try:
        return np.asarray(obs.privileged[key], dtype=np.float64)
    except KeyError:
        raise KeyError(
            f"the scripted policy needs obs.privileged[{key!r}]; got {sorted(obs.privileged)}"
        ) from None


def table_z(obs: Observation) -> float:
    return float(_p(obs, "table_z")[0])


def grasp_point(obs: Observation, name: str, offset: np.ndarray) -> np.ndarray:
    """Centre of the object at a height the fingers can reach, shifted by the grasp offset."""
    c, h = _p(obs, f"{name}_pos"), _p(obs, f"{name}_half_size")
    z = max(c[2], table_z(obs) + PAD_CLEARANCE, c[2] + h[2] - TOP_REACH)
    return np.array([c[0] + offset[0], c[1] + offset[1], z])


def held(obs: Observation, name: str) -> bool:
    """Whether the object is still between the fingers (close to the gripper site)."""
    c, h = _p(obs, f"{name}_pos"), _p(obs, f"{name}_half_size")
    return bool(np.linalg.norm(c - obs.eef_pos) < np.linalg.norm(h) + 0.03)


def pick(name: str, offset: np.ndarray) -> list[Move]:
    above = lambda o: grasp_point(o, name, offset) + [0, 0, HOVER]  # noqa: E731
    return [
        Move("approach", above, OPEN, tol=0.012),
        Move("descend", lambda o: grasp_point(o, name, offset), OPEN, tol=0.006, speed=0.6),
        Move("grasp", lambda o: o.eef_pos.copy(), CLOSE, tol=1.0, min_steps=8),
        Move(
            "lift",
            lambda o: np.array([o.eef_pos[0], o.eef_pos[1], table_z(o) + LIFT]),
            CLOSE,
            tol=0.015,
            check_lift=name,
        ),
    ]


def place(name: str, target: str, inside: bool) -> list[Move]:
    """Carry the held object over the target and lower it until its bottom reaches the surface."""

    def over(o: Observation) -> np.ndarray:
        shift = _p(o, f"{target}_pos")[:2] - _p(o, f"{name}_pos")[:2]
        return np.array([o.eef_pos[0] + shift[0], o.eef_pos[1] + shift[1], table_z(o) + LIFT])

    def down(o: Observation) -> np.ndarray:
        tc, th = _p(o, f"{target}_pos"), _p(o, f"{target}_half_size")
        oc, oh = _p(o, f"{name}_pos"), _p(o, f"{name}_half_size")
        surface = tc[2] + th[2] + (0.01 if inside else 0.004)  # "in": let go just above the rim
        goal = over(o)
        goal[2] = o.eef_pos[2] + surface - (oc[2] - oh[2])
        return goal

    up = lambda o: o.eef_pos + [0, 0, HOVER]  # noqa: E731
    return [
        Move("carry", over, CLOSE, tol=0.01, holding=name, max_steps=80),
        Move("lower", down, CLOSE, tol=0.005, speed=0.5, holding=name),
        Move("release", lambda o: o.eef_pos.copy(), OPEN, tol=1.0, min_steps=6),
        Move("retreat", up, OPEN, tol=0.02, max_steps=20),
    ]


def push(name: str, region: str, obs: Observation, offset: np.ndarray) -> list[Move]:
    """Push the object along the straight line from where it is now to the region's centre; the
    grasp offset shifts the pusher's line (off-centre pushes turn the object or miss it)."""
    start, goal = _p(obs, f"{name}_pos"), _p(obs, f"{region}_pos")
    d = goal[:2] - start[:2]
    d = d / max(np.linalg.norm(d), 1e-6)
    reach = float(np.abs(_p(obs, f"{name}_half_size")[:2]) @ np.abs(d)) + 0.016
    low = table_z(obs) + PAD_CLEARANCE

    def behind(o: Observation, z: float) -> np.ndarray:
        xy = _p(o, f"{name}_pos")[:2] - d * (reach + 0.02) + offset
        return np.array([xy[0], xy[1], z])

    def through(o: Observation) -> np.ndarray:
        xy = _p(o, f"{region}_pos")[:2] - d * reach + offset
        return np.array([xy[0], xy[1], low])

    def arrived(o: Observation) -> bool:
        return bool(np.linalg.norm(_p(o, f"{name}_pos")[:2] - goal[:2]) < 0.012)

    return [
        Move("approach", lambda o: behind(o, low + HOVER), CLOSE, tol=0.012),
        Move("descend", lambda o: behind(o, low), CLOSE, tol=0.006, speed=0.6),
        Move("push", through, CLOSE, tol=0.006, speed=0.4, max_steps=90, done=arrived),
        Move("retreat", lambda o: o.eef_pos + [0, 0, HOVER], CLOSE, tol=0.02, max_steps=20),
    ]


def articulate(name: str, opening: bool, travel: float, offset: np.ndarray) -> list[Move]:
    """Grasp the handle and slide it along the articulation's axis (centre -> handle, horizontal)."""

    def axis(o: Observation) -> np.ndarray:
        a = _p(o, f"{name}_handle_pos") - _p(o, f"{name}_pos")
        a[2] = 0.0
        return a / max(np.linalg.norm(a), 1e-6)

    def handle(o: Observation) -> np.ndarray:
        return _p(o, f"{name}_handle_pos") + [offset[0], offset[1], 0.0]

    goal = travel if opening else 0.0

    def slide(o: Observation) -> np.ndarray:
        return o.eef_pos + axis(o) * (goal - float(_p(o, f"{name}_joint")[0]))

    def slid(o: Observation) -> bool:
        return abs(goal - float(_p(o, f"{name}_joint")[0])) < 0.006

    return [
        Move("approach", lambda o: handle(o) + [0, 0, HOVER], OPEN, tol=0.012),
        Move("descend", handle, OPEN, tol=0.006, speed=0.6),
        Move("grasp", lambda o: o.eef_pos.copy(), CLOSE, tol=1.0, min_steps=8),
        Move("slide", slide, CLOSE, tol=0.004, speed=0.5, max_steps=60, done=slid),
        Move("release", lambda o: o.eef_pos.copy(), OPEN, tol=1.0, min_steps=6),
        Move("retreat", lambda o: o.eef_pos + [0, 0, HOVER], OPEN, tol=0.02, max_steps=20),
    ]


def plan(goal: Subgoal, obs: Observation, offset: np.ndarray, drawer_travel: float) -> list[Move]:
    """The moves that achieve one subgoal from the current observation."""
    p, args = goal.predicate, goal.args
    if p in ("on", "in"):
        return pick(args[0], offset) + place(args[0], args[1], inside=p == "in")
    if p == "at":
        return push(args[0], args[1], obs, offset)
    if p in ("open", "close"):
        return articulate(args[0], p == "open", drawer_travel, offset)
    raise ValueError(f"the scripted policy cannot plan predicate {p!r} (subgoal {goal})")
