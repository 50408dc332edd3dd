"""MuJoCo geoms -> static Rerun geometry, attached to the frames of their bodies.

Which geoms are drawn: see `visual_geoms`. Every column of every chunk carries its own schema
metadata (about 1 kB per column in a file), so one entity per geom made the tabletop scene
~0.4 MB per episode. Primitives (boxes, spheres, ellipsoids, capsules, cylinders) are therefore
batched: one entity per body and shape, one instance per geom, coloured by material and mean
texture colour. Meshes and textured planes go through rerun-loader-mjcf's `log_geom` (with
their textures); untextured planes (which the loader skips) are drawn as flat quads.
"""

from __future__ import annotations

import mujoco
import numpy as np
import rerun as rr
from rerun_loader_mjcf import MJCFLogger

G = mujoco.mjtGeom
SHAPES = {  # primitive geom type -> entity name of the batch
    G.mjGEOM_BOX: "boxes",
    G.mjGEOM_SPHERE: "spheres",
    G.mjGEOM_ELLIPSOID: "ellipsoids",
    G.mjGEOM_CAPSULE: "capsules",
    G.mjGEOM_CYLINDER: "cylinders",
}
SOLID = rr.components.FillMode.Solid


BODY_FRAME_PREFIX = "body/"


def body_frame(name: str) -> str:
    """The named transform frame of a body: its geometry is drawn in it, and one entity of
    batched transforms places every body frame (see `scene.py`)."""
    return f"{BODY_FRAME_PREFIX}{name}"


def body_name(model: mujoco.MjModel, body: int) -> str:
    return model.body(body).name or f"body_{body}"  # the loader's naming


def geom_name(model: mujoco.MjModel, geom: int) -> str:
    return model.geom(geom).name or f"geom_{geom}"


def _alpha(model: mujoco.MjModel, geom: int) -> float:
    mat = model.geom_matid[geom]
    return float(model.mat_rgba[mat, 3] if mat >= 0 else model.geom_rgba[geom, 3])


def visual_geoms(model: mujoco.MjModel, body: int) -> list[int]:
    """The geoms drawn for a body, close to what MuJoCo's renderer shows by default: groups 0-2
    and not fully transparent, except that a collision geom is left out when the same body has a
    visual-only geom (no contacts) in a higher group. That hides robosuite's collision boxes
    (group 0) under LIBERO's visual meshes (group 1) but keeps a floor that collides next to
    visual-only table legs in the same group."""
    geoms = [int(g) for g in np.flatnonzero(model.geom_bodyid == body)]
    geoms = [g for g in geoms if model.geom_group[g] <= 2 and _alpha(model, g) > 0]
    visual_only = {g for g in geoms if model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0}
    top = max((model.geom_group[g] for g in visual_only), default=-1)
    return [g for g in geoms if g in visual_only or model.geom_group[g] >= top]


def geom_rgba(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """uint8 RGBA as MuJoCo shades it on average: the material colour (or the geom's own) times
    the mean colour of the material's texture, which primitives here are drawn without."""
    mat = model.geom_matid[geom]
    rgba = np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom], dtype=np.float64)
    if has_texture(model, geom):
        tex = model.tex(model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB]).data
        rgba[:3] *= tex.reshape(-1, tex.shape[-1])[:, :3].mean(axis=0) / 255.0
    return np.round(np.clip(rgba, 0, 1) * 255).astype(np.uint8)


def has_texture(model: mujoco.MjModel, geom: int) -> bool:
    mat = model.geom_matid[geom]
    return bool(mat >= 0 and model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB] >= 0)


def quat_wxyz_to_xyzw(quat_wxyz: np.ndarray) -> np.ndarray:
    """MuJoCo stores quaternions as wxyz, Rerun takes xyzw (works on (..., 4) arrays)."""
    q = np.asarray(quat_wxyz)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def primitive_batch(model: mujoco.MjModel, shape: int, geoms: list[int]):
    """One archetype holding every geom of one primitive shape (in the body frame)."""
    pos, quat = model.geom_pos[geoms], model.geom_quat[geoms]
    size = model.geom_size[geoms]
    common = {
        "quaternions": quat_wxyz_to_xyzw(quat),
        "colors": [geom_rgba(model, g) for g in geoms],
        "fill_mode": SOLID,
    }
    if shape == G.mjGEOM_BOX:
        return rr.Boxes3D(half_sizes=size, centers=pos, **common)
    if shape == G.mjGEOM_SPHERE:
        return rr.Ellipsoids3D(half_sizes=np.repeat(size[:, :1], 3, axis=1), centers=pos, **common)
    if shape == G.mjGEOM_ELLIPSOID:
        return rr.Ellipsoids3D(half_sizes=size, centers=pos, **common)
    if shape == G.mjGEOM_CYLINDER:
        return rr.Cylinders3D(lengths=2 * size[:, 1], radii=size[:, 0], centers=pos, **common)
    if shape == G.mjGEOM_CAPSULE:  # Rerun places a capsule by its first end, MuJoCo by its centre
        mats = np.empty((len(geoms), 9))
        for k, q in enumerate(quat):
            mujoco.mju_quat2Mat(mats[k], q)
        first_end = pos - mats.reshape(-1, 3, 3)[:, :, 2] * size[:, 1:2]
        return rr.Capsules3D(lengths=2 * size[:, 1], radii=size[:, 0], translations=first_end, **common)
    raise ValueError(f"not a batched primitive: geom type {shape}")


def plane_quad(model: mujoco.MjModel, geom: int) -> rr.Mesh3D:
    """A flat rectangle for a plane geom (size 0 means infinite: drawn at the model's extent)."""
    extent = max(float(model.stat.extent), 1.0)
    hx, hy = (s if s > 0 else extent for s in model.geom_size[geom, :2])
    return rr.Mesh3D(
        vertex_positions=[[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]],
        triangle_indices=[[0, 1, 2], [0, 2, 3]],
        vertex_normals=[[0, 0, 1]] * 4,
        vertex_colors=np.tile(geom_rgba(model, geom), (4, 1)),
    )


def log_body_geometry(rec: rr.RecordingStream, logger: MJCFLogger, body: int) -> list[str]:
    """Log the static geometry of one body; returns the entity paths written."""
    model, paths = logger.model, logger.paths
    name = body_name(model, body)
    frame = rr.CoordinateFrame(body_frame(name))
    root = f"{paths.visual_root}/{name}"
    written = []
    by_shape: dict[int, list[int]] = {}
    for g in visual_geoms(model, body):
        kind = int(model.geom_type[g])
        if kind in SHAPES:
            by_shape.setdefault(kind, []).append(g)
            continue
        entity = f"{root}/{geom_name(model, g)}"
        local = rr.InstancePoses3D(
            translations=[model.geom_pos[g]], quaternions=[quat_wxyz_to_xyzw(model.geom_quat[g])]
        )
        if kind == G.mjGEOM_PLANE and not has_texture(model, g):
            rec.log(entity, plane_quad(model, g), frame, local, static=True)
        elif kind in (G.mjGEOM_PLANE, G.mjGEOM_MESH):
            rec.log(entity, frame, local, static=True)
            logger.log_geom(entity, model.geom(g), rec)
        else:
            continue  # height fields, SDFs: not drawn
        written.append(entity)
    for kind, geoms in by_shape.items():
        entity = f"{root}/{SHAPES[kind]}"
        rec.log(entity, primitive_batch(model, kind, geoms), frame, static=True)
        written.append(entity)
    return written
