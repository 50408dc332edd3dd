"""The 3-D view's lighter copy of the scene and its disk cache (issue 24 item 5).

The view is drawn from a copy with smaller textures and simplified meshes; the env's own model
(what the physics steps and the policy's cameras render) must stay as it was, and a second build
of the same scene must reuse the cached conversion, never a stale or broken file."""

from __future__ import annotations

import copy

import mujoco
import numpy as np
import pytest
import trimesh
import viser

from app.display_scene import DisplaySettings, cluster_decimate, display_model, model_key
from app.display_scene_cache import DisplaySceneCache
from app.scene_view import SceneView
from sct_core.envs.base import SceneInfo


def sphere_xml(faces: np.ndarray, vertices: np.ndarray) -> str:
    """A model with a fine sphere mesh (group 1), a collision box (group 0) and a 256² texture."""
    verts = " ".join(f"{x:.6f}" for x in vertices.reshape(-1))
    face = " ".join(str(i) for i in faces.reshape(-1))
    return f"""<mujoco>
  <asset>
    <texture name="checker" type="2d" builtin="checker" width="256" height="256" rgb1="1 0 0" rgb2="0 0 1"/>
    <material name="mat" texture="checker"/>
    <mesh name="ball" vertex="{verts}" face="{face}"/>
  </asset>
  <worldbody>
    <geom name="floor" type="box" size="1 1 .01" material="mat" group="1"/>
    <body name="ball" pos="0 0 .3"><freejoint/>
      <geom type="mesh" mesh="ball" group="1" rgba=".2 .6 .2 1"/>
      <geom type="sphere" size=".1" group="0" rgba="1 1 1 1"/>
    </body>
  </worldbody>
</mujoco>"""


@pytest.fixture(scope="module")
def sphere():
    return trimesh.creation.icosphere(subdivisions=5, radius=0.1)  # 20480 faces


@pytest.fixture(scope="module")
def model(sphere):
    return mujoco.MjModel.from_xml_string(sphere_xml(sphere.faces, sphere.vertices))


@pytest.fixture
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


SMALL = DisplaySettings(texture_side=64, mesh_faces=800)


def test_clustering_keeps_the_surface_with_fewer_faces(sphere):
    verts, faces, kept, _ = cluster_decimate(sphere.vertices, sphere.faces, 800)
    assert 100 < len(faces) <= 800 and len(kept) == len(faces)
    radius = np.linalg.norm(verts, axis=1)
    assert np.all(np.abs(radius - 0.1) < 0.02)  # every vertex still near the sphere (cells are 0.2/28)
    area = trimesh.Trimesh(verts, faces).area
    assert area == pytest.approx(4 * np.pi * 0.1**2, rel=0.15)  # a closed surface, not a few shards


def test_a_mesh_that_fits_comes_back_unchanged(sphere):
    verts, faces, kept, _ = cluster_decimate(sphere.vertices, sphere.faces, len(sphere.faces))
    np.testing.assert_array_equal(faces, sphere.faces)
    np.testing.assert_array_equal(verts, sphere.vertices)
    np.testing.assert_array_equal(kept, np.arange(len(sphere.faces)))


def test_the_display_copy_is_lighter_and_the_model_untouched(model):
    before = copy.deepcopy(model)
    key = model_key(model, (0,), SMALL)
    shown, stats = display_model(model, (0,), SMALL)
    assert shown is not model
    mesh = int(shown.geom_dataid[shown.geom_type == mujoco.mjtGeom.mjGEOM_MESH][0])
    assert shown.mesh_facenum[mesh] <= 800 < model.mesh_facenum[mesh] == 20480
    assert (stats.faces_before, stats.faces_after) == (20480, int(shown.mesh_facenum[mesh]))
    tex = int(np.flatnonzero(shown.tex_type == mujoco.mjtTexture.mjTEXTURE_2D)[0])
    assert (shown.tex_width[tex], shown.tex_height[tex]) == (64, 64) and model.tex_width[tex] == 256
    assert (stats.texture_side_before, stats.texture_side_after) == (256, 64)
    # the shrunk checker still has both colours (a box filter, not one corner)
    adr = int(shown.tex_adr[tex])
    small = shown.tex_data[adr : adr + 64 * 64 * 3].reshape(64, 64, 3)
    assert small[..., 0].max() > 200 and small[..., 2].max() > 200
    # the hidden group's geom is transparent in the copy only
    collision = np.flatnonzero(model.geom_group == 0)
    assert np.all(shown.geom_rgba[collision, 3] == 0) and np.all(model.geom_rgba[collision, 3] == 1)
    assert stats.hidden_geoms == len(collision)
    for name in ("mesh_vert", "mesh_face", "mesh_facenum", "tex_data", "tex_width", "geom_rgba"):
        np.testing.assert_array_equal(getattr(model, name), getattr(before, name), err_msg=name)
    assert model_key(model, (0,), SMALL) == key != model_key(model, (0,), DisplaySettings())


def _build(server, model, cache, settings=SMALL) -> SceneView:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    view = SceneView(server, settings, cache)
    view.ensure_model(SceneInfo(model, (), 0.05, hidden_geom_groups=(0,)), data.xpos, data.xquat)
    return view


def _build_elsewhere(model, cache) -> SceneView:
    """`_build` on a server of its own, stopped again (the view's counters stay readable)."""
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        return _build(s, model, cache)
    finally:
        s.stop()


def _glbs(server) -> dict[str, bytes]:
    return {
        h.name: h.glb_data
        for h in server.scene._handle_from_node_name.values()
        if isinstance(h, (viser.GlbHandle, viser.BatchedGlbHandle))
    }


def test_a_second_build_uses_the_cache_and_sends_the_same_meshes(model, tmp_path):
    cache = DisplaySceneCache(tmp_path)
    s1 = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    s2 = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        first = _build(s1, model, cache)
        assert first.conversions >= 2 and not first.cache_hit
        assert len(list(tmp_path.glob("scene-*.npz"))) == 1
        second = _build(s2, model, cache)
        assert second.conversions == 0 and second.cache_hit
        assert _glbs(s2) == _glbs(s1) and len(_glbs(s1)) >= 2
        # the sphere the view sends is the simplified one
        faces_sent = first.mujoco.mj_model.mesh_facenum.max()
        assert faces_sent <= 800
        # the page says the view is simplified; the loading note is gone once it is built
        nodes = s1.scene._handle_from_node_name
        assert "3-D view only" in nodes["/sct/display_note"].text and "/sct/loading" not in nodes
    finally:
        s1.stop()
        s2.stop()


def test_a_corrupt_or_stale_cache_file_is_rebuilt_not_trusted(model, tmp_path, server):
    cache = DisplaySceneCache(tmp_path)
    key = model_key(model, (0,), SMALL)
    cache.path(key).parent.mkdir(parents=True, exist_ok=True)
    cache.path(key).write_bytes(b"PK\x03\x04 not a zip")
    view = _build(server, model, cache)
    assert view.conversions > 0 and not view.cache_hit
    assert cache.load(key) is not None  # rewritten whole
    # a file written for another scene under this name (stale): its key does not match
    other = mujoco.MjModel.from_xml_string(
        "<mujoco><worldbody><geom type='box' size='.1 .1 .1' group='1'/></worldbody></mujoco>"
    )
    other_key = model_key(other, (0,), SMALL)
    _build_elsewhere(other, cache)
    cache.path(key).write_bytes(cache.path(other_key).read_bytes())
    assert cache.load(key) is None
    again = _build_elsewhere(model, cache)
    assert again.conversions > 0 and not again.cache_hit


def test_a_cached_payload_for_other_geometry_is_not_sent(model, tmp_path, server):
    """A node whose converted mesh differs from the cached one (here: the cache holds a payload
    whose vertex count does not match) is converted again."""
    cache = DisplaySceneCache(tmp_path)
    key = model_key(model, (0,), SMALL)
    _build_elsewhere(model, cache)
    stored = cache.load(key)
    name = next(iter(stored))
    stored[name] = (b"not a glb", stored[name][1] + 1)
    cache.save(key, stored)
    view = _build(server, model, cache)
    assert view.conversions == 1 and _glbs(server)[name] != b"not a glb"


def test_the_browser_is_not_asked_for_levels_of_detail(model, tmp_path, server):
    """mjviser asks for them on a mesh of > 2000 vertices (the 20480-face sphere, kept whole here)."""
    _build(server, model, DisplaySceneCache(tmp_path), DisplaySettings(texture_side=64, mesh_faces=0))
    nodes = server.scene._handle_from_node_name.values()
    ball = [h for h in nodes if isinstance(h, viser.BatchedGlbHandle) and "ball" in h.name]
    assert ball and all(h.lod == "off" for h in ball)


def test_settings_are_validated():
    with pytest.raises(ValueError, match="texture_side"):
        DisplaySettings(texture_side=-1)
    with pytest.raises(ValueError):
        DisplaySettings(mesh_faces=5)


# -- the real LIBERO scene -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def libero_env():
    pytest.importorskip("libero.libero", reason="needs the [libero] extra")
    from sct_core.envs.factory import make_env

    env = make_env("libero", "spatial", image_size=64, cameras=("agentview",))
    yield env
    env.close()


@pytest.mark.libero
def test_libero_view_is_light_and_the_policy_sees_the_full_scene(libero_env, server, tmp_path):
    obs = libero_env.reset(0, 0)
    image_before = np.array(obs.images["agentview"])
    info = libero_env.scene_info()
    model = info.model
    key = model_key(model, info.hidden_geom_groups, DisplaySettings())
    framewidth = float(model.vis.scale.framewidth)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    view = SceneView(server, cache=DisplaySceneCache(tmp_path))
    view.ensure_model(info, data.xpos, data.xquat)
    st = view.display_stats
    assert st.texture_side_before == 4096 and st.texture_side_after <= 512
    assert st.faces_after < 0.3 * st.faces_before and st.faces_before > 250_000
    shown = view.mujoco.mj_model
    assert shown is not model
    tex2d = shown.tex_type == mujoco.mjtTexture.mjTEXTURE_2D
    assert shown.tex_width[tex2d].max() <= 512 and shown.tex_height[tex2d].max() <= 512
    for mesh in np.flatnonzero(shown.mesh_texcoordnum > 0):  # every face's corners have texture coordinates
        fadr, n = shown.mesh_faceadr[mesh], shown.mesh_facenum[mesh]
        assert shown.mesh_facetexcoord[fadr : fadr + n].max() < shown.mesh_texcoordnum[mesh]
    # the env's model is the one it had (mjviser's own edits land on the copy too)
    assert model_key(model, info.hidden_geom_groups, DisplaySettings()) == key
    assert float(model.vis.scale.framewidth) == framewidth
    assert libero_env.scene_info().model is model
    # and the policy's camera renders what it rendered before the view was built
    obs = libero_env.reset(0, 0)
    np.testing.assert_array_equal(np.array(obs.images["agentview"]), image_before)
