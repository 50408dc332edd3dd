"""Mesh size control for recordings: vertex-clustering decimation and a scene-wide face budget.

A LIBERO scene holds ~300k mesh faces (42k for one bowl); logged as they are, they put ~16 MB of
geometry into every episode file. Vertex clustering (snap vertices to a grid, merge each cell,
drop faces that collapse) needs no extra dependency and keeps the silhouette, which is all a
replay needs.
"""

from __future__ import annotations

import numpy as np


def face_caps(face_counts: list[int] | np.ndarray, budget: int) -> np.ndarray:
    """Per-mesh face limits whose total fits `budget`: meshes under a common cap keep all their
    faces, larger ones are cut to the cap (water filling). No cut when the total fits already."""
    counts = np.asarray(face_counts, dtype=np.int64)
    if budget < 1:
        raise ValueError(f"budget must be >= 1 face, got {budget}")
    if counts.sum() <= budget:
        return counts.copy()
    lo, hi = 0, int(counts.max())
    while lo < hi:  # the largest cap with sum(min(counts, cap)) <= budget
        mid = (lo + hi + 1) // 2
        lo, hi = (mid, hi) if np.minimum(counts, mid).sum() <= budget else (lo, mid - 1)
    return np.minimum(counts, max(lo, 1))


def _cluster(corners: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Snap the (F, 3, 3) face corners to a grid of `cell`: (cluster centroids, per-corner
    cluster ids (F, 3), indices of the faces that stay triangles, each kept once)."""
    points = corners.reshape(-1, 3)
    cells = np.floor((points - points.min(axis=0)) / cell).astype(np.int64)
    dims = cells.max(axis=0) + 1
    _, ids, counts = np.unique(
        (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2], return_inverse=True, return_counts=True
    )
    ids = ids.reshape(-1)
    centroids = np.stack([np.bincount(ids, points[:, k]) / counts for k in range(3)], axis=1)
    ids = ids.reshape(-1, 3)
    distinct = (ids[:, 0] != ids[:, 1]) & (ids[:, 1] != ids[:, 2]) & (ids[:, 0] != ids[:, 2])
    faces = np.flatnonzero(distinct)
    tri = np.sort(ids[faces], axis=1)
    _, first = np.unique((tri[:, 0] * len(counts) + tri[:, 1]) * len(counts) + tri[:, 2], return_index=True)
    return centroids, ids, faces[np.sort(first)]


def decimate(
    vertices: np.ndarray, texcoords: np.ndarray | None, max_faces: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """Reduce an exploded triangle mesh (vertices (3F, 3), one per face corner, as the loader
    stores meshes) to at most `max_faces` faces.

    Returns exploded (vertices, faces, flat normals, texcoords of the surviving corners). The
    grid cell starts where a surface of the mesh's area would keep about `max_faces` faces (two
    per cell) and grows by 25% until the mesh fits."""
    corners = np.asarray(vertices, dtype=np.float64).reshape(-1, 3, 3)
    n = len(corners)
    if max_faces < 1:
        raise ValueError(f"max_faces must be >= 1, got {max_faces}")
    if n <= max_faces:
        kept, new_corners = np.arange(n), corners
    else:
        area = (
            0.5
            * np.linalg.norm(
                np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1
            ).sum()
        )
        cell = max(float(np.sqrt(2.0 * area / max_faces)), 1e-9)
        while True:
            centroids, ids, kept = _cluster(corners, cell)
            if len(kept) <= max_faces:
                break
            cell *= 1.25
        new_corners = centroids[ids[kept]]
    normals = np.cross(new_corners[:, 1] - new_corners[:, 0], new_corners[:, 2] - new_corners[:, 0])
    normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
    out_vertices = new_corners.reshape(-1, 3).astype(np.float32)
    out_faces = np.arange(len(out_vertices), dtype=np.int32).reshape(-1, 3)
    out_normals = np.repeat(normals, 3, axis=0).astype(np.float32)
    out_uv = None if texcoords is None else np.asarray(texcoords).reshape(-1, 3, 2)[kept].reshape(-1, 2)
    return out_vertices, out_faces, out_normals, out_uv
