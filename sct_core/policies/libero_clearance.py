"""Room around a grasp on LIBERO: the open fingers and the Panda hand against the scene's geom boxes.

The scripted LIBERO expert (`scripted_libero`) picks its rim grasp by these tests. Boxes are the
privileged `{name}_boxes` rows (centre 3, rotation 9 row-major with the box's axes as columns,
half extents 3). Sizes of the Panda gripper are read off robosuite's model (the collision geoms
`gripper0_hand_collision` and the finger pads, relative to the grip site with the hand pointing down).
"""

from __future__ import annotations

import numpy as np

from sct_core.envs.base import Observation

FINGER_REACH = 0.045  # the outer finger's outer face from the grasp point with the gripper open
FINGER_HALF = 0.01  # half the width of a finger (and its thickness, roughly)
# the hand's collision box, relative to the grip site: ~10.4 cm either way along the finger axis,
# 3.5 cm across, from 2.4 to 12.6 cm above the site (a grasp next to the wooden cabinet put it on
# the cabinet's top edge, 17 cm above the bowl: spatial task 2 state 5, task 6 states 1, 4, 9)
HAND_HALF_ALONG, HAND_HALF_ACROSS, HAND_LOW, HAND_HIGH = 0.104, 0.035, 0.024, 0.126
# the hand's box grown by this much (along, across, up and down) must touch nothing: less below,
# where the hand's underside sits 2.4 cm over the grip site, about a ramekin's top by a bowl's rim
HAND_ROOM = np.array([0.01, 0.01, 0.003])


def obstacles(obs: Observation, exclude: str) -> list[np.ndarray]:
    """Oriented boxes (15,) of everything but `exclude`: each geom's box where the env gives them
    (`{name}_boxes`), else the name's world box; flat regions (nothing to hit) are left out."""
    boxes = []
    for key in obs.privileged:
        if not key.endswith("_half_size") or key == f"{exclude}_half_size":
            continue
        name = key[: -len("_half_size")]
        if f"{name}_boxes" in obs.privileged:
            boxes.extend(np.asarray(obs.privileged[f"{name}_boxes"], np.float64).reshape(-1, 15))
        elif np.asarray(obs.privileged[key])[2] > 0.003:
            centre, half = np.asarray(obs.privileged[f"{name}_pos"]), np.asarray(obs.privileged[key])
            boxes.append(np.concatenate([centre, np.eye(3).ravel(), half]))
    return boxes


def clearance(points: np.ndarray, boxes: list[np.ndarray]) -> float:
    """Smallest distance from any of `points` (P, 3) to any oriented box (0 inside one)."""
    best = np.inf
    for box in boxes:
        local = (points - box[:3]) @ box[3:12].reshape(3, 3)  # into the box frame (R^T p)
        outside = np.maximum(np.abs(local) - box[12:], 0.0)
        best = min(best, float(np.linalg.norm(outside, axis=1).min()))
    return best


def finger_points(grasp: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Sample points of both open fingers around a grasp point: each finger a column from the grasp
    height up, FINGER_REACH - FINGER_HALF along the axis on either side, FINGER_HALF wide."""
    across = np.array([-axis[1], axis[0]])
    points = []
    for along in (-1.0, 1.0):
        for w in (-FINGER_HALF, 0.0, FINGER_HALF):
            xy = grasp[:2] + along * (FINGER_REACH - FINGER_HALF) * axis + w * across
            points.extend([xy[0], xy[1], grasp[2] + dz] for dz in (0.0, 0.025, 0.05))
    return np.asarray(points)


def hand_box(grasp: np.ndarray, axis: np.ndarray, above: float = 0.0) -> np.ndarray:
    """The Panda hand's box (15,) with the grip site at `grasp` and the fingers closing along the xy
    unit `axis`, stretched `above` upwards (the hand's path down from a hover point)."""
    low, high = grasp[2] + HAND_LOW, grasp[2] + HAND_HIGH + above
    rot = np.array([[axis[0], -axis[1], 0.0], [axis[1], axis[0], 0.0], [0.0, 0.0, 1.0]])
    centre = np.array([grasp[0], grasp[1], (low + high) / 2])
    return np.concatenate([centre, rot.ravel(), [HAND_HALF_ALONG, HAND_HALF_ACROSS, (high - low) / 2]])


def boxes_overlap(a: np.ndarray, b: np.ndarray, grow: float | np.ndarray = 0.0) -> bool:
    """Whether two oriented boxes intersect, `a` grown by `grow` (per axis of `a`) (the separating axis
    test: they are apart iff some face normal or edge cross product separates them)."""
    ra, rb = a[3:12].reshape(3, 3), b[3:12].reshape(3, 3)
    ha, hb = a[12:] + grow, b[12:]
    d = b[:3] - a[:3]
    axes = [*ra.T, *rb.T]
    axes += [np.cross(u, v) for u in ra.T for v in rb.T]
    for axis in axes:
        norm = float(np.linalg.norm(axis))
        if norm < 1e-9:  # parallel edges: their cross product separates nothing new
            continue
        axis = axis / norm
        if abs(float(d @ axis)) > float(np.abs(axis @ ra) @ ha + np.abs(axis @ rb) @ hb):
            return False
    return True


def any_overlap(hands: np.ndarray, boxes: np.ndarray, grow: float | np.ndarray = 0.0) -> bool:
    """Whether any of the boxes `hands` (S, 15), all with the same axes, grown by `grow`, intersects
    any of `boxes` (K, 15): `boxes_overlap` for all pairs at once."""
    if len(hands) == 0 or len(boxes) == 0:
        return False
    ra, ha = hands[0, 3:12].reshape(3, 3), hands[0, 12:] + grow
    rb, hb = boxes[:, 3:12].reshape(-1, 3, 3), boxes[:, 12:]
    a_axes = np.broadcast_to(ra.T, (len(boxes), 3, 3))  # (K, 3 axes, xyz)
    b_axes = np.transpose(rb, (0, 2, 1))
    cross = np.cross(a_axes[:, :, None, :], b_axes[:, None, :, :]).reshape(len(boxes), 9, 3)
    axes = np.concatenate([a_axes, b_axes, cross], axis=1)  # (K, 15, 3)
    norm = np.linalg.norm(axes, axis=2, keepdims=True)
    valid = norm[..., 0] > 1e-9
    axes = axes / np.maximum(norm, 1e-9)
    reach_a = np.abs(axes @ ra) @ ha  # (K, 15)
    reach_b = np.einsum("klj,kj->kl", np.abs(np.einsum("kli,kij->klj", axes, rb)), hb)
    d = boxes[None, :, :3] - hands[:, None, :3]  # (S, K, 3)
    proj = np.abs(np.einsum("skx,klx->skl", d, axes))
    separated = (proj > reach_a + reach_b) & valid
    return bool((~separated.any(axis=2)).any())
