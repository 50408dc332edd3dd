"""The 3-D view: the MuJoCo scene drawn by mjviser plus the SCT overlays.

Overlays: the executed end-effector path (perturbed segments in a second colour), the bare
policy's counterfactual path, the previous run's path (after "Re-run"), a marker where the gate
opened, and arrows for the policy's translation and the LWME mean translation.
"""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh
import viser
from mjviser import ViserMujocoScene

from app.action_arrows import ActionArrows
from app.display_scene import DisplaySettings, DisplayStats, display_model, model_key
from app.display_scene_cache import DisplaySceneCache
from sct_core.envs.base import SceneInfo
from sct_core.rotations import quat_to_matrix

# Colours (RGB 0-255): chosen to read on viser's light background.
EXECUTED = (31, 119, 180)
PERTURBED = (255, 127, 14)
BARE = (150, 150, 150)
PREVIOUS = (148, 103, 189)
# Earlier runs kept beside the current one (re-runs and forks), newest first.
KEPT_COLOURS = (PREVIOUS, (140, 86, 75), (227, 119, 194))
FORK = (20, 20, 20)
GATE = (214, 39, 40)

# The gate label floats above its dot, off the perturbed segment it marks.
GATE_LABEL_OFFSET = (0.0, 0.0, 0.06)
# Ambient light in place of the environment map (`SceneView._light_rendering`): three.js lights a
# face with intensity / pi of its colour, so a face no other light reaches draws at about a third
# of its colour (linear; mid grey on screen for a white wall).
AMBIENT_INTENSITY = 1.0
# The note saying what the 3-D view simplified sits this far (m) under the first view's target.
DISPLAY_NOTE_BELOW = 0.25


def camera_pose(
    model: mujoco.MjModel,
    body_xpos: np.ndarray,
    body_xquat: np.ndarray,
    camera: str = "agentview",
    turn_deg: float = 35.0,
):
    """Initial viewer camera: look at the objects (free-joint bodies; the model centre if none)
    from the direction of the policy's `camera`, turned `turn_deg` about +z for depth, 60 % farther.
    Without that camera: from the front-right, above. Body poses are a step record's (or the reset
    frame's). Returns (position, look_at), each (3,)."""
    xpos = np.asarray(body_xpos, dtype=np.float64)
    free = model.jnt_bodyid[model.jnt_type == mujoco.mjtJoint.mjJNT_FREE]
    target = xpos[free].mean(axis=0) if len(free) else np.asarray(model.stat.center, dtype=float)
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if cam >= 0:
        body = model.cam_bodyid[cam]  # a fixed camera sits at cam_pos in its body's frame
        cam_xpos = xpos[body] + quat_to_matrix(body_xquat[body]) @ model.cam_pos[cam]
        offset = 1.6 * (cam_xpos - target)
    else:
        offset = 1.6 * np.array([0.8, -0.45, 0.55]) / np.linalg.norm([0.8, -0.45, 0.55])
    a = np.deg2rad(turn_deg)
    rot = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return target + rot @ offset, target


def segments(points: np.ndarray) -> np.ndarray:
    """Consecutive point pairs (N, 3) -> (N-1, 2, 3); fewer than 2 points give one degenerate pair
    (viser needs at least one segment)."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(p) < 2:
        p = np.repeat(p[:1] if len(p) else np.zeros((1, 3), np.float32), 2, axis=0)
    return np.stack([p[:-1], p[1:]], axis=1)


def linear_rgb(rgb) -> np.ndarray:
    """sRGB 0-255 -> the linear 0-255 values three.js expects in vertex colours (it takes vertex
    colours as linear and encodes the output to sRGB, so unconverted ones drew pale: (31,119,180)
    came out as about (130,193,212); uniform colours are converted by three.js itself)."""
    c = np.asarray(rgb, dtype=np.float64) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.round(255.0 * lin).astype(np.uint8)


def segment_colors(perturbed: np.ndarray, n_points: int) -> np.ndarray:
    """Per-segment colours (N-1, 2, 3): a segment is perturbed when the step ending it was.

    Always per-vertex, even for one segment: viser's client switches a line's material between a
    uniform colour (a (3,) array) and vertex colours without recompiling its shader, so a path
    created with one colour and later given per-segment colours drew white until a reload. The
    values are linear (`linear_rgb`), as three.js reads vertex colours."""
    flags = np.asarray(perturbed, dtype=bool).reshape(-1)[1:n_points]
    colors = np.where(flags[:, None], linear_rgb(PERTURBED), linear_rgb(EXECUTED)).astype(np.uint8)
    if len(colors) == 0:
        colors = linear_rgb(EXECUTED)[None]
    return np.repeat(colors[:, None, :], 2, axis=1)


def matte(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """`mesh` with its flat (vertex) colours on a matte, non-metal material, in place.

    mjviser sends flat-coloured geoms (primitives, untextured or cube-mapped meshes) as glTF with
    vertex colours and no material, and three.js's glTF loader draws those with its default
    material, which is fully metallic: no diffuse light, only reflections. Without an environment
    map to reflect (`SceneView._light_rendering`) a face that mirrors neither of viser's two
    directional lights towards the camera drew solid black (one of the walls round a LIBERO table)
    and ambient light could not reach any of them. Textured meshes already come non-metal.
    The colours become linear (`linear_rgb`), as three.js reads vertex colours: on a lit matte
    material MuJoCo's dark grey (0.2) otherwise drew as a pale mid grey."""
    if isinstance(mesh.visual, trimesh.visual.ColorVisuals):
        colors = np.array(mesh.visual.vertex_colors)
        colors[:, :3] = linear_rgb(colors[:, :3])
        material = trimesh.visual.material.PBRMaterial(metallicFactor=0.0, roughnessFactor=1.0)
        mesh.visual = trimesh.visual.TextureVisuals(material=material)
        mesh.visual.vertex_attributes["color"] = colors
    return mesh


class _MatteScene:
    """`server.scene` as mjviser sees it: the same scene, its meshes made `matte` and turned into
    glTF here (`add_glb` / `add_batched_glb`, as viser's trimesh methods do), each payload kept in
    `glbs` for the disk cache; a payload in `cached` for the node's name and vertex count is sent
    as it is (no conversion). `exported` counts the meshes converted."""

    def __init__(self, scene, cached: dict[str, tuple[bytes, int]] | None = None):
        self._scene = scene
        self._cached = cached or {}
        self.glbs: dict[str, tuple[bytes, int]] = {}
        self.exported = 0

    def __getattr__(self, name: str):
        return getattr(self._scene, name)

    def _glb(self, name: str, mesh: trimesh.Trimesh) -> bytes:
        hit = self._cached.get(name)
        if hit is not None and hit[1] == len(mesh.vertices):
            self.glbs[name] = hit
            return hit[0]
        glb = matte(mesh).export(file_type="glb")
        self.exported += 1
        self.glbs[name] = (glb, len(mesh.vertices))
        return glb

    def add_mesh_trimesh(self, name: str, mesh: trimesh.Trimesh, **kwargs):
        return self._scene.add_glb(name, self._glb(name, mesh), **kwargs)

    def add_batched_meshes_trimesh(self, name, mesh, batched_wxyzs, batched_positions, **kwargs):
        # mjviser asks big meshes for levels of detail, which the browser computes when the mesh
        # arrives (a mesh simplification per mesh, in JavaScript); the display copy is simplified
        # already (`app.display_scene`), so it is drawn as it is
        kwargs["lod"] = "off"
        return self._scene.add_batched_glb(
            name, self._glb(name, mesh), batched_wxyzs, batched_positions, **kwargs
        )


class _MatteServer:
    """The viser server handed to mjviser (it has no option for the material): `_MatteScene`."""

    def __init__(self, server: viser.ViserServer, scene: _MatteScene | None = None):
        self._server = server
        self.scene = scene if scene is not None else _MatteScene(server.scene)

    def __getattr__(self, name: str):
        return getattr(self._server, name)


class SceneView:
    """Owns the 3-D scene of one viser server. Not thread-safe: the session calls it under its lock.

    The scene is drawn from a simplified copy of the env's model (`app.display_scene`: smaller
    textures, fewer faces per mesh; the env's model, its physics and the policy's camera images
    are untouched), its converted meshes kept in `cache` for the next start."""

    def __init__(
        self,
        server: viser.ViserServer,
        display: DisplaySettings | None = None,
        cache: DisplaySceneCache | None = None,
    ):
        self.server = server
        self.display = display if display is not None else DisplaySettings()
        self.cache = cache if cache is not None else DisplaySceneCache()
        self.display_stats: DisplayStats | None = None
        self.conversions = 0  # meshes converted to glTF (not found in the cache), all builds
        self.cache_hit = False  # the last build found its converted meshes in the cache
        self.mujoco: ViserMujocoScene | None = None
        self._model: mujoco.MjModel | None = None
        self._mocap_bodies = np.zeros(0, dtype=int)
        self.executed = None
        self.bare = None
        self.previous = None
        self.gate_marker = None
        self.arrows = None
        self.server.scene.set_up_direction("+z")

    # -- model ----------------------------------------------------------------------------------

    def ensure_model(self, info: SceneInfo, body_xpos: np.ndarray, body_xquat: np.ndarray) -> bool:
        """Build the mjviser scene for `info.model` unless it is already drawn; True when (re)built.
        The body poses (the reset frame) place the initial viewer camera; `info` says which geom
        groups and whether sites to hide (robosuite's collision geoms and site markers on LIBERO)."""
        model = info.model
        if model is self._model:
            return False
        self.server.scene.reset()
        self.server.scene.set_up_direction("+z")
        status = self.server.scene.add_label(
            "/sct/loading", "building the 3-D view...", position=tuple(float(x) for x in model.stat.center)
        )
        key = model_key(model, info.hidden_geom_groups, self.display)
        cached = self.cache.load(key)
        shown, self.display_stats = display_model(model, info.hidden_geom_groups, self.display)
        scene = _MatteScene(self.server.scene, cached)
        self.mujoco = ViserMujocoScene(_MatteServer(self.server, scene), shown, num_envs=1)
        self.conversions += scene.exported
        self.cache_hit = cached is not None and scene.exported == 0
        if scene.exported:
            try:
                self.cache.save(key, scene.glbs)
            except OSError:  # a read-only cache folder: the next start converts again
                pass
        status.remove()
        self._light_rendering()
        # Our overlays are in world coordinates: the scene must not follow a robot link.
        self.mujoco.camera_tracking_enabled = False
        if info.hidden_geom_groups or info.hide_sites:
            for group in info.hidden_geom_groups:
                self.mujoco.geom_groups_visible[group] = False
            if info.hide_sites:
                self.mujoco.site_groups_visible[:] = [False] * len(self.mujoco.site_groups_visible)
            # mjviser 0.0.14 offers no public way to apply these short of rebuilding every handle
            # (seconds for a LIBERO scene); this is what its own group checkboxes call.
            self.mujoco._sync_visibilities()
        self._model = model
        # Bodies driven by mocap are drawn from mocap arrays, ordered by mocap id.
        ids = np.flatnonzero(model.body_mocapid >= 0)
        self._mocap_bodies = ids[np.argsort(model.body_mocapid[ids])]
        look_at = self._set_camera(model, body_xpos, body_xquat)
        self._show_display_note(look_at)
        self._add_overlays()
        return True

    def _show_display_note(self, look_at: tuple[float, float, float]) -> None:
        """Say in the scene, under the point the first view looks at, what was simplified for
        display (nothing when nothing was)."""
        st = self.display_stats
        if st is None or (st.faces_after, st.texture_side_after) == (st.faces_before, st.texture_side_before):
            return
        self.server.scene.add_label(
            "/sct/display_note",
            f"3-D view only: {st.faces_after // 1000}k of {st.faces_before // 1000}k faces, textures "
            f"<= {st.texture_side_after} px (physics and policy camera: full scene)",
            position=(look_at[0], look_at[1], look_at[2] - DISPLAY_NOTE_BELOW),
        )

    def _light_rendering(self) -> None:
        """Lighting a browser without a GPU can draw: under software WebGL, viser's cascaded shadow
        maps and mjviser's image-based lighting took most of each frame, and those frames hold up
        the page's input handling (docs/app.md, "Latency"). viser's default lights stay, unshadowed.

        Without the environment map nothing lit a surface from every side: viser's two default
        lights are directional, a key light from above tilted a little sideways and a fill from
        straight below, so a vertical face turned away from the key light gets no light from them
        (one of the walls round a LIBERO table; `matte` says why it drew black rather than dark).
        An ambient light (a uniform, as cheap as no light) gives every face that floor."""
        self.server.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.server.scene.configure_environment_map(None)
        self.server.scene.add_light_ambient("/lights/ambient", intensity=AMBIENT_INTENSITY)

    def _set_camera(self, model: mujoco.MjModel, body_xpos: np.ndarray, body_xquat: np.ndarray) -> tuple:
        position, look_at = (tuple(float(x) for x in v) for v in camera_pose(model, body_xpos, body_xquat))
        self.server.initial_camera.position = position
        self.server.initial_camera.look_at = look_at
        for client in self.server.get_clients().values():
            client.camera.position = position
            client.camera.look_at = look_at
        return look_at

    def _add_overlays(self) -> None:
        scene = self.server.scene
        empty = segments(np.zeros((1, 3)))
        # The previous run is drawn wider, under the current one: where both runs agree it shows
        # as a purple border around the blue path; where they part, on its own.
        self.kept = [
            scene.add_line_segments(f"/sct/kept_path_{i}", empty, colour, thickness=0.02 - 0.004 * i)
            for i, colour in enumerate(KEPT_COLOURS)
        ]
        self.kept_forks = [
            scene.add_icosphere(f"/sct/kept_fork_{i}", radius=0.012, color=colour, visible=False)
            for i, colour in enumerate(KEPT_COLOURS)
        ]
        self.previous = self.kept[0]
        self.fork_marker = scene.add_icosphere("/sct/fork_point", radius=0.012, color=FORK, visible=False)
        self.bare = scene.add_line_segments("/sct/bare_path", empty, BARE, thickness=0.005)
        self.executed = scene.add_line_segments(
            "/sct/executed_path", empty, segment_colors(np.zeros(1, bool), 1), thickness=0.008
        )
        self.gate_marker = scene.add_icosphere("/sct/gate_open", radius=0.01, color=GATE, visible=False)
        self.gate_label = scene.add_label(
            "/sct/gate_open/label", "gate opened", position=GATE_LABEL_OFFSET, visible=False
        )
        self.arrows = ActionArrows(scene)
        for line in self.kept:
            line.visible = False

    # -- per step -------------------------------------------------------------------------------

    def update_bodies(self, body_xpos: np.ndarray, body_xquat: np.ndarray) -> None:
        """Pose every body from a step record's (nbody, 3) positions and (nbody, 4) wxyz quats."""
        assert self.mujoco is not None, "ensure_model() first"
        xmat = quat_to_matrix(np.asarray(body_xquat, dtype=np.float64))
        pos = np.asarray(body_xpos, dtype=np.float64)
        self.mujoco.update_from_arrays(
            pos[None],
            xmat[None],
            mocap_pos=pos[self._mocap_bodies][None],
            mocap_quat=np.asarray(body_xquat, dtype=np.float64)[self._mocap_bodies][None],
        )

    def update_paths(self, executed: np.ndarray, bare: np.ndarray, perturbed: np.ndarray) -> None:
        """Executed path (N, 3) coloured by `perturbed` (N,), and the bare counterfactual path."""
        with self.server.atomic():
            self.executed.points = segments(executed)
            self.executed.colors = segment_colors(perturbed, len(executed))
            self.bare.points = segments(bare)

    def show_previous(self, path: np.ndarray | None) -> None:
        """The path of the run before the last "Re-run", for comparison (None hides it)."""
        self.show_kept([] if path is None else [(path, None)])

    def show_kept(self, runs: list[tuple[np.ndarray, np.ndarray | None]]) -> None:
        """Earlier runs' paths (newest first, up to len(KEPT_COLOURS)), each drawn wider than the
        current path and under it, with a dot at the point a fork left it (None: no fork)."""
        for i, (line, dot) in enumerate(zip(self.kept, self.kept_forks, strict=True)):
            path, fork = runs[i] if i < len(runs) else (None, None)
            line.visible = path is not None and len(path) >= 2
            if line.visible:
                line.points = segments(path)
            dot.visible = fork is not None
            if fork is not None:
                dot.position = tuple(float(x) for x in fork)

    def mark_fork(self, position: np.ndarray | None) -> None:
        """A dark dot where the current run was forked from its parent (None hides it)."""
        self.fork_marker.visible = position is not None
        if position is not None:
            self.fork_marker.position = tuple(float(x) for x in position)

    def mark_gate(self, position: np.ndarray | None, step: int = -1) -> None:
        """The red dot where the gate opened; `step` is the page's (1-based) step."""
        visible = position is not None
        if visible:
            self.gate_marker.position = tuple(np.asarray(position, dtype=float))
            self.gate_label.text = f"gate opened (step {step})"
        self.gate_marker.visible = visible
        self.gate_label.visible = visible

    def clear_overlays(self) -> None:
        self.update_paths(np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1, bool))
        self.mark_gate(None)
        self.arrows.hide()
