"""A lighter copy of an env's MjModel for the 3-D view only (issue 24 item 5).

A LIBERO scene carries ~307k mesh faces and textures up to 4096²; converting that for the browser
(mjviser builds glTF, PNG-encodes every texture) took most of the app's start, and software WebGL
then draws every face. The page does not need that detail, so the view is built from a copy whose
textures are shrunk to `DisplaySettings.texture_side` and whose meshes are simplified to at most
`DisplaySettings.mesh_faces` faces each (vertex clustering), with the geoms the page hides anyway
(robosuite's collision geoms) made transparent, which mjviser skips. The env's own model, which
the physics steps and the policy's cameras render, is never written (`display_model` copies it).
"""

from __future__ import annotations

import copy
import hashlib
from dataclasses import dataclass

import mujoco
import numpy as np
from PIL import Image

_TEX_2D = int(mujoco.mjtTexture.mjTEXTURE_2D)
_MESH = int(mujoco.mjtGeom.mjGEOM_MESH)
# Raised when what `display_model` makes from a model changes, so older cached scenes are rebuilt.
FORMAT_VERSION = 2
# Texture space is cut into UV_BINS² squares; corners in different squares are never merged.
UV_BINS = 8


@dataclass(frozen=True)
class DisplaySettings:
    """How far the 3-D view's copy is simplified (0 in a field: that part is left as it is)."""

    texture_side: int = 512
    """Largest side of a 2-D texture in the view."""
    mesh_faces: int = 3000
    """Most faces one mesh keeps in the view."""

    def __post_init__(self) -> None:
        for name in ("texture_side", "mesh_faces"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0, got {value!r}")
        if 0 < self.texture_side < 8 or 0 < self.mesh_faces < 12:
            raise ValueError(f"texture_side must be 0 or >= 8 and mesh_faces 0 or >= 12, got {self}")

    @property
    def off(self) -> bool:
        return self.texture_side == 0 and self.mesh_faces == 0


# What the view is built from: a change in any of these makes another display scene.
_KEY_FIELDS = (
    "geom_type", "geom_dataid", "geom_matid", "geom_group", "geom_rgba", "geom_size", "geom_pos",
    "geom_quat", "geom_bodyid", "body_parentid", "body_weldid", "body_mocapid", "body_pos", "body_quat",
    "mesh_vertadr", "mesh_vertnum", "mesh_faceadr", "mesh_facenum", "mesh_texcoordadr",
    "mesh_texcoordnum", "mesh_vert", "mesh_face", "mesh_texcoord", "mesh_facetexcoord",
    "mat_rgba", "mat_texid", "tex_type", "tex_width", "tex_height", "tex_nchannel", "tex_adr",
    "tex_data", "site_type", "site_size", "site_rgba", "site_group", "site_bodyid", "site_pos", "site_quat",
)  # fmt: skip


def model_key(model: mujoco.MjModel, hidden_groups: tuple[int, ...], settings: DisplaySettings) -> str:
    """A digest of everything the view is built from (geometry, materials, textures, sites, the
    hidden groups and `settings`): equal keys, equal display scenes."""
    h = hashlib.blake2b(digest_size=16)
    h.update(repr((FORMAT_VERSION, sorted(hidden_groups), settings)).encode())
    for name in _KEY_FIELDS:
        a = np.ascontiguousarray(getattr(model, name))
        h.update(f"{name}{a.dtype.str}{a.shape}".encode())
        h.update(a.reshape(-1).view(np.uint8) if a.size else b"")
    return h.hexdigest()


def cluster_decimate(
    vertices: np.ndarray, faces: np.ndarray, max_faces: int, labels: np.ndarray | None = None
):
    """Simplify a triangle mesh to at most `max_faces` faces by vertex clustering: vertices in one
    cell of a regular grid (and with one of the non-negative int `labels`, if given) become one
    (their mean), faces that collapse are dropped; the grid is coarsened until the mesh fits.
    Returns (vertices (V', 3), faces (F', 3) into them, the indices of the faces kept in `faces`,
    and for each input vertex the new vertex it became (-1: none)); a mesh that fits already
    comes back as it was."""
    vertices = np.asarray(vertices, dtype=np.float64)
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= max_faces:
        return vertices, faces, np.arange(len(faces)), np.arange(len(vertices))
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    span = float(np.max(hi - lo)) or 1.0
    cells = max(2, int(np.sqrt(max_faces)))  # a sphere of n² cells keeps about n² faces
    while True:
        q = np.minimum(np.floor((vertices - lo) * (cells / span)).astype(np.int64), cells - 1)
        cell = (q[:, 0] * cells + q[:, 1]) * cells + q[:, 2]
        if labels is not None:
            cell = cell * (int(labels.max()) + 1) + labels
        _, cluster = np.unique(cell, return_inverse=True)
        f = cluster.reshape(-1)[faces]
        keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
        if keep.sum() <= max_faces or cells <= 2:
            break
        cells = max(2, int(cells * 0.8))
    kept = np.flatnonzero(keep)
    used, local = np.unique(f[kept], return_inverse=True)
    cluster = cluster.reshape(-1)
    counts = np.bincount(cluster)
    centres = np.stack([np.bincount(cluster, vertices[:, k])[used] for k in range(3)], axis=1)
    centres /= counts[used, None]
    new_index = np.full(len(counts), -1)
    new_index[used] = np.arange(len(used))
    return centres, local.reshape(-1, 3), kept, new_index[cluster]


@dataclass(frozen=True)
class DisplayStats:
    """What `display_model` changed: faces of the meshes drawn before and after, the largest
    texture side before and after, and how many geoms it made transparent."""

    faces_before: int
    faces_after: int
    texture_side_before: int
    texture_side_after: int
    hidden_geoms: int


def display_model(
    model: mujoco.MjModel, hidden_groups: tuple[int, ...], settings: DisplaySettings
) -> tuple[mujoco.MjModel, DisplayStats]:
    """A copy of `model` for the 3-D view: `hidden_groups`' geoms transparent (mjviser skips
    those), each 2-D texture shrunk to `settings.texture_side`, each mesh simplified to
    `settings.mesh_faces` faces, and no convex-hull polygons (the view never draws hulls, and the
    simplified vertices no longer match them). `model` itself is not written."""
    m = copy.deepcopy(model)
    hidden = np.isin(m.geom_group, np.asarray(hidden_groups, dtype=int)) & (m.geom_rgba[:, 3] > 0)
    m.geom_rgba[hidden, 3] = 0.0
    drawn = np.unique(m.geom_dataid[(m.geom_type == _MESH) & (m.geom_rgba[:, 3] > 0)])
    faces_before = int(m.mesh_facenum[drawn].sum())
    if settings.mesh_faces:
        painted = _textured_meshes(m)
        for mesh_id in drawn:
            _decimate_mesh(m, int(mesh_id), settings.mesh_faces, int(mesh_id) in painted)
    if m.nmeshpoly:
        m.mesh_polynum[:] = 0
    side_before = side_after = 0
    for tex in range(m.ntex):
        if int(m.tex_type[tex]) != _TEX_2D:
            continue  # cube maps: mjviser only averages their faces' colours
        side_before = max(side_before, int(m.tex_width[tex]), int(m.tex_height[tex]))
        if settings.texture_side:
            _shrink_texture(m, tex, settings.texture_side)
        side_after = max(side_after, int(m.tex_width[tex]), int(m.tex_height[tex]))
    stats = DisplayStats(
        faces_before, int(m.mesh_facenum[drawn].sum()), side_before, side_after, int(hidden.sum())
    )
    return m, stats


def _textured_meshes(m: mujoco.MjModel) -> set[int]:
    """Meshes some visible geom draws with a 2-D texture (mjviser draws the others in one colour)."""
    out = set()
    for g in np.flatnonzero((m.geom_type == _MESH) & (m.geom_rgba[:, 3] > 0) & (m.geom_matid >= 0)):
        tex = m.mat_texid[m.geom_matid[g]]
        tex = tex[tex >= 0]
        if len(tex) and np.any(m.tex_type[tex] == _TEX_2D):
            out.add(int(m.geom_dataid[g]))
    return out


def _decimate_mesh(m: mujoco.MjModel, mesh_id: int, max_faces: int, painted: bool) -> None:
    """Simplify mesh `mesh_id` of `m` in place: its first vertices and faces are overwritten and
    its counts lowered (the arrays' sizes cannot change; the rest of its slots go unused).
    `painted`: a texture is drawn on it, so texture seams are kept."""
    nface = int(m.mesh_facenum[mesh_id])
    if nface <= max_faces:
        return
    vadr, nvert = int(m.mesh_vertadr[mesh_id]), int(m.mesh_vertnum[mesh_id])
    fadr = int(m.mesh_faceadr[mesh_id])
    old_faces = m.mesh_face[fadr : fadr + nface].astype(np.int64)
    textured = int(m.mesh_texcoordnum[mesh_id]) > 0
    tadr = int(m.mesh_texcoordadr[mesh_id])
    if textured:  # each face corner's texture coordinate, read before anything is overwritten
        uv = m.mesh_texcoord[tadr + m.mesh_facetexcoord[fadr : fadr + nface].reshape(-1)]
    labels = None
    if textured and painted:
        # corners far apart in the texture (the two sides of a seam) are not merged: their mean
        # would sample the texture between them, a streak along the seam
        vertex_uv = np.zeros((nvert, 2))
        vertex_uv[old_faces.reshape(-1)] = uv
        bins = np.clip(np.floor(vertex_uv * UV_BINS), 0, UV_BINS - 1).astype(np.int64)
        labels = bins[:, 0] * UV_BINS + bins[:, 1]
    verts, faces, kept, new_index = cluster_decimate(
        m.mesh_vert[vadr : vadr + nvert], old_faces, max_faces, labels
    )
    m.mesh_vert[vadr : vadr + len(verts)] = verts
    m.mesh_face[fadr : fadr + len(faces)] = faces
    if textured:
        # A kept face keeping its own corners' texture coordinates would stretch a tiny patch of
        # the texture over a face many times its size (a blotchy look): each new vertex gets the
        # mean texture coordinate of the corners merged into it instead.
        target = new_index[old_faces.reshape(-1)]
        ok = target >= 0
        counts = np.maximum(np.bincount(target[ok], minlength=len(verts)), 1)
        mean = np.stack([np.bincount(target[ok], uv[ok, k], minlength=len(verts)) for k in range(2)], axis=1)
        m.mesh_texcoord[tadr : tadr + len(verts)] = mean / counts[:, None]
        m.mesh_facetexcoord[fadr : fadr + len(faces)] = faces
        m.mesh_texcoordnum[mesh_id] = len(verts)
    m.mesh_vertnum[mesh_id] = len(verts)
    m.mesh_facenum[mesh_id] = len(faces)


def _shrink_texture(m: mujoco.MjModel, tex: int, side: int) -> None:
    """Shrink 2-D texture `tex` of `m` in place so that neither side exceeds `side` (aspect kept)."""
    w, h, nc = int(m.tex_width[tex]), int(m.tex_height[tex]), int(m.tex_nchannel[tex])
    if max(w, h) <= side or nc not in (1, 3, 4):
        return
    scale = side / max(w, h)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    adr = int(m.tex_adr[tex])
    pixels = m.tex_data[adr : adr + w * h * nc].reshape(h, w, nc)
    image = Image.fromarray(pixels[..., 0] if nc == 1 else pixels)
    small = np.asarray(image.resize((nw, nh), Image.Resampling.BOX), dtype=np.uint8).reshape(-1)
    m.tex_data[adr : adr + small.size] = small
    m.tex_width[tex], m.tex_height[tex] = nw, nh
