"""Small mesh-geometry helpers shared by the networks' mesh sampling, the glTF export and the renderers."""

from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    Args:
        vertices: ``(N, 3)`` positions (computed in float64 whatever their dtype).
        triangles: ``(F, 3)`` vertex indices; a triangle's normal follows its winding (right hand).
    Returns:
        ``(N, 3)`` float64: at each vertex the normalised sum of ``(v1 - v0) x (v2 - v0)`` over its
        triangles (each of length twice the triangle's area), ``+z`` where that sum is zero (a vertex of
        no triangle).
    """
    v = np.asarray(vertices, dtype=np.float64)
    tri = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    nrm = np.zeros_like(v)
    if len(tri):
        corners = v[tri]  # (F, 3, 3)
        face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])  # (F, 3)
        # per vertex, the faces where it is corner 0, then corner 1, then corner 2, each in face order:
        # the order of np.add.at over the corners (the same sums to the bit), at a fraction of its time
        at = tri.T.reshape(-1)  # (3F,)
        weights = np.tile(face, (3, 1))  # (3F, 3)
        for k in range(3):
            nrm[:, k] = np.bincount(at, weights=weights[:, k], minlength=len(v))
    length = np.linalg.norm(nrm, axis=1, keepdims=True)
    return np.where(length > 1e-12, nrm / np.maximum(length, 1e-12), np.array([0.0, 0.0, 1.0]))
