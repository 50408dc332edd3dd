"""MuJoCo scene -> Rerun: geometry once, then only the transforms of bodies that move.

Geometry comes from rerun-loader-mjcf's `MJCFLogger` (tested with mujoco 3.17 and rerun 0.41).
Two gaps are filled here: planes without a texture (the loader skips them with a print) are
drawn as flat quads, and textures are shrunk to `max_texture` pixels per side so a scene with
4096² textures (LIBERO) does not put tens of megabytes into every episode file.
"""

from __future__ import annotations

import contextlib
import io
import warnings

import cv2
import mujoco
import numpy as np
import rerun as rr
from rerun_loader_mjcf import MJCFLogger

from sct_core.recording.columns import TRANSFORM, ColumnBuffer


def quat_wxyz_to_xyzw(quat: np.ndarray) -> np.ndarray:
    """MuJoCo stores quaternions as wxyz, Rerun takes xyzw (works on (..., 4) arrays)."""
    q = np.asarray(quat)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


class _ShrunkTextureLogger(MJCFLogger):
    """`MJCFLogger` whose textures are downsampled to at most `max_texture` pixels per side."""

    def __init__(self, model: mujoco.MjModel, prefix: str, max_texture: int) -> None:
        super().__init__(model, entity_path_prefix=prefix)
        self.max_texture = max_texture

    def _get_texture(self, tex_id: int) -> np.ndarray:  # overrides the loader's texture read
        tex = super()._get_texture(tex_id)
        h, w = tex.shape[:2]
        scale = self.max_texture / max(h, w)
        if scale >= 1.0:
            return tex
        size = (max(1, round(w * scale)), max(1, round(h * scale)))
        return cv2.resize(tex, size, interpolation=cv2.INTER_AREA).reshape(size[1], size[0], -1)


def _body_name(model: mujoco.MjModel, body_id: int) -> str:
    return model.body(body_id).name or f"body_{body_id}"  # the loader's naming


def _geom_name(model: mujoco.MjModel, geom_id: int) -> str:
    return model.geom(geom_id).name or f"geom_{geom_id}"


class SceneLogger:
    """Logs one MuJoCo model's geometry (static) and the poses of its moving bodies (per step).

    A body moves unless it is welded to the world (`body_weldid == 0`); only moving bodies get a
    transform per step, the others keep the pose logged with the geometry.
    """

    def __init__(self, model: mujoco.MjModel, prefix: str, max_texture: int = 256) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model must be a mujoco.MjModel, got {type(model).__name__}")
        if max_texture < 1:
            raise ValueError(f"max_texture must be >= 1 pixel, got {max_texture}")
        self.model = model
        self._logger = _ShrunkTextureLogger(model, prefix, max_texture)
        self.moving_bodies = np.flatnonzero(model.body_weldid != 0)
        self._last: np.ndarray | None = None  # (moving bodies, 7) poses last buffered
        self.body_paths = [self._logger.paths.body_path(_body_name(model, b)) for b in range(model.nbody)]

    def log_geometry(self, rec: rr.RecordingStream) -> None:
        """Log every visual geom once and the model's initial body poses."""
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # the loader prints when it skips a plane
                self._logger.log_model(recording=rec)
        except NotImplementedError as err:  # a geom type the loader cannot draw (hfield, sdf)
            warnings.warn(f"scene geometry in the recording is incomplete: {err}", stacklevel=2)
        self._log_untextured_planes(rec)

    def add_poses(
        self, buffer: ColumnBuffer, step: int, sim_time: float, xpos: np.ndarray, xquat: np.ndarray
    ) -> None:
        """Buffer the world poses (xpos (nbody, 3), xquat (nbody, 4) wxyz) of the moving bodies
        whose pose changed since they were last logged (the viewer holds the last pose)."""
        nbody = self.model.nbody
        if np.shape(xpos) != (nbody, 3) or np.shape(xquat) != (nbody, 4):
            raise ValueError(
                f"body poses must have shapes ({nbody}, 3) and ({nbody}, 4) for this model, "
                f"got {np.shape(xpos)} and {np.shape(xquat)}"
            )
        pose = np.concatenate([xpos, quat_wxyz_to_xyzw(xquat)], axis=1)[self.moving_bodies]
        changed = np.ones(len(pose), bool) if self._last is None else np.any(pose != self._last, axis=1)
        for k in np.flatnonzero(changed):
            entity = self.body_paths[self.moving_bodies[k]]
            buffer.add(entity, TRANSFORM, step, sim_time, (pose[k, :3], pose[k, 3:]))
        self._last = pose

    def _log_untextured_planes(self, rec: rr.RecordingStream) -> None:
        model, paths = self.model, self._logger.paths
        extent = max(float(model.stat.extent), 1.0)
        for g in range(model.ngeom):
            if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE:
                continue
            mat = model.geom_matid[g]
            if mat >= 0 and model.mat_texid[mat, mujoco.mjtTextureRole.mjTEXROLE_RGB] >= 0:
                continue  # textured planes are drawn by the loader
            body = _body_name(model, model.geom_bodyid[g])
            hx, hy = (s if s > 0 else extent for s in model.geom_size[g, :2])  # 0 means infinite
            rgba = model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[g]
            path = f"{paths.visual_root}/{body}/{_geom_name(model, g)}"
            rec.log(path, rr.CoordinateFrame(paths.body_frame(body)), static=True)
            rec.log(
                path,
                rr.InstancePoses3D(
                    translations=[model.geom_pos[g]], quaternions=[quat_wxyz_to_xyzw(model.geom_quat[g])]
                ),
                static=True,
            )
            rec.log(
                path,
                rr.Mesh3D(
                    vertex_positions=[[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]],
                    triangle_indices=[[0, 1, 2], [0, 2, 3]],
                    vertex_normals=[[0, 0, 1]] * 4,
                    vertex_colors=np.tile((np.asarray(rgba) * 255).astype(np.uint8), (4, 1)),
                ),
                static=True,
            )
