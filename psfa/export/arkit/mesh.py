"""Mesh helpers for the ARKit rig and the reference-face correspondence: boundary loops, the mirror map,
a graph Laplacian, biharmonic interpolation and graph distances.

All functions are pure (arrays in, arrays out). Positions are ``(N, 3)`` in mm, x to the subject's left,
y up, z to the camera; triangles ``(F, 3)`` int.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
import scipy.sparse
import scipy.sparse.csgraph
import scipy.sparse.linalg

from psfa.topology import TopologyError


def edges(triangles: np.ndarray) -> np.ndarray:
    """``(E, 2)`` unique undirected edges, each sorted."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """The mesh's boundary loops as ordered vertex arrays (holes: mouth, eyes; and the outer rim).

    A boundary edge belongs to one triangle only; loops are followed edge to edge. Raises
    :class:`TopologyError` when the boundary is not a set of simple loops.
    """
    directed = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    key = np.sort(directed, axis=1)
    _, inverse, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = directed[counts[inverse.reshape(-1)] == 1]
    nxt: dict[int, int] = {}
    for a, b in boundary:
        if int(a) in nxt:
            raise TopologyError("mesh boundary is not a set of simple loops (a vertex starts two boundary edges)")
        nxt[int(a)] = int(b)
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        v = nxt[start]
        while v != start:
            if v in seen or v not in nxt:
                raise TopologyError("mesh boundary is not a set of simple loops")
            loop.append(v)
            seen.add(v)
            v = nxt[v]
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def loop_containing(loops: list[np.ndarray], vertices: list[int], what: str) -> np.ndarray:
    """The loop that holds all of ``vertices``; :class:`TopologyError` naming ``what`` if none does."""
    for loop in loops:
        if all(v in set(loop.tolist()) for v in vertices):
            return loop
    raise TopologyError(f"no boundary loop of the mesh holds the {what} vertices {vertices}")


def split_loop(loop: np.ndarray, points: np.ndarray, a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
    """Cut a closed loop at its vertices ``a`` and ``b`` into two open paths from ``a`` to ``b``
    (both ends included), the one with the larger mean y first (upper, lower)."""
    loop = np.roll(loop, -int(np.flatnonzero(loop == a)[0]))
    j = int(np.flatnonzero(loop == b)[0])
    one = loop[: j + 1]
    two = np.concatenate([loop[j:], loop[:1]])[::-1]
    if points[one[1:-1], 1].mean() >= points[two[1:-1], 1].mean():
        return one, two
    return two, one


def mirror_map(points: np.ndarray, tolerance_mm: float = 6.0) -> np.ndarray:
    """``(N,)`` index of each vertex's mirror partner across the x = 0 plane.

    A one-to-one assignment (Hungarian) between the points and their reflections; vertices on the
    mid-plane map to themselves. Raises :class:`TopologyError` when the mesh is not left/right
    symmetric in its connectivity (a partner is farther than ``tolerance_mm``).
    """
    p = np.asarray(points, np.float64)
    q = p * np.array([-1.0, 1.0, 1.0])
    cost = ((p[:, None, :] - q[None, :, :]) ** 2).sum(-1)
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    perm = np.empty(len(p), dtype=np.int64)
    perm[rows] = cols
    worst = float(np.sqrt(cost[rows, cols].max()))
    if worst > tolerance_mm:
        raise TopologyError(f"the mesh is not left/right symmetric (a mirror partner is {worst:.1f} mm away)")
    return perm


def symmetrize(points: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """The average of a mesh and its reflection (``(N, 3)``): exactly symmetric under ``mirror``."""
    p = np.asarray(points, np.float64)
    return 0.5 * (p + p[mirror] * np.array([-1.0, 1.0, 1.0]))


def mirror_field(field: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """Reflect a displacement field ``(N, 3)``: the field of the other side."""
    return field[mirror] * np.array([-1.0, 1.0, 1.0])


def laplacian(points: np.ndarray, triangles: np.ndarray) -> scipy.sparse.csr_matrix:
    """``(N, N)`` graph Laplacian with inverse-edge-length weights, rows normalised (``x - mean of
    neighbours``); positive semi-definite in its symmetric part, robust on irregular triangulations."""
    n = len(points)
    e = edges(triangles)
    w = 1.0 / np.maximum(np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1), 1e-6)
    a = scipy.sparse.coo_matrix((np.r_[w, w], (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    deg = np.asarray(a.sum(axis=1)).ravel()
    return (scipy.sparse.identity(n) - scipy.sparse.diags(1.0 / np.maximum(deg, 1e-12)) @ a).tocsr()


def graph_distance(points: np.ndarray, triangles: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """``(N,)`` shortest path length in mm along mesh edges from the nearest of ``sources``."""
    n = len(points)
    e = edges(triangles)
    w = np.linalg.norm(points[e[:, 0]] - points[e[:, 1]], axis=1)
    g = scipy.sparse.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    d = scipy.sparse.csgraph.dijkstra(g, directed=False, indices=np.asarray(sources, dtype=np.int64), min_only=True)
    return np.asarray(d)


def biharmonic(lap: scipy.sparse.csr_matrix, fixed: np.ndarray, values: np.ndarray) -> np.ndarray:
    """The smoothest field taking ``values`` on ``fixed`` vertices: minimise ``||L x||^2``.

    Args:
        lap: ``(N, N)`` Laplacian from :func:`laplacian`.
        fixed: ``(C,)`` vertex indices with given values (at least one per connected component).
        values: ``(C,)`` or ``(C, D)``.
    Returns:
        ``(N,)`` or ``(N, D)`` float64.
    """
    n = lap.shape[0]
    vals = np.asarray(values, np.float64)
    flat = vals.ndim == 1
    vals = vals[:, None] if flat else vals
    fixed = np.asarray(fixed, dtype=np.int64)
    out = np.zeros((n, vals.shape[1]))
    out[fixed] = vals
    free = np.setdiff1d(np.arange(n), fixed)
    if free.size:
        q = (lap.T @ lap).tocsr()
        rhs = -(q[free][:, fixed] @ vals)
        a = q[free][:, free] + scipy.sparse.identity(free.size) * 1e-10
        out[free] = scipy.sparse.linalg.splu(a.tocsc()).solve(rhs)
    return out[:, 0] if flat else out


def smoothstep(t: np.ndarray) -> np.ndarray:
    """``3t^2 - 2t^3`` of ``t`` clipped to [0, 1]; ``smoothstep(t) + smoothstep(1 - t) = 1``."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def closest_on_triangles(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray,
                         allowed: np.ndarray | None = None, candidates: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """Closest surface point of a triangle mesh to each query point.

    Args:
        points: ``(Q, 3)`` queries.
        vertices, triangles: the mesh, ``(V, 3)`` and ``(F, 3)``.
        allowed: optional ``(Q, F)`` bool mask of the triangles each query may land on.
        candidates: triangles tried per query (those with the nearest centroids).
    Returns:
        ``(Q,)`` triangle index and ``(Q, 3)`` barycentric coordinates of the closest point.
    """
    import scipy.spatial

    p = np.asarray(points, np.float64)
    v = np.asarray(vertices, np.float64)
    tri = np.asarray(triangles, np.int64)
    cent = v[tri].mean(axis=1)
    k = min(candidates if allowed is None else len(tri), len(tri))
    if allowed is None:
        _, cand = scipy.spatial.cKDTree(cent).query(p, k=k)
        cand = cand.reshape(len(p), k)
    else:
        cand = np.broadcast_to(np.arange(len(tri)), (len(p), len(tri)))
    a, b, c = (v[tri[cand, i]] for i in range(3))  # (Q, k, 3)
    bary = _closest_barycentric(p[:, None, :], a, b, c)
    q = bary[..., :1] * a + bary[..., 1:2] * b + bary[..., 2:] * c
    dist = ((q - p[:, None, :]) ** 2).sum(-1)
    if allowed is not None:
        dist = np.where(allowed, dist, np.inf)
    best = np.argmin(dist, axis=1)
    rows = np.arange(len(p))
    return cand[rows, best], bary[rows, best]


def _closest_barycentric(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric coordinates ``(..., 3)`` of the point of triangle ``abc`` closest to ``p`` (the
    region tests of the standard point-triangle algorithm, vectorised)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(-1), (ac * ap).sum(-1)
    bp = p - b
    d3, d4 = (ab * bp).sum(-1), (ac * bp).sum(-1)
    cp = p - c
    d5, d6 = (ab * cp).sum(-1), (ac * cp).sum(-1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    eps = 1e-18
    denom = va + vb + vc
    v_in = vb / np.where(np.abs(denom) < eps, eps, denom)
    w_in = vc / np.where(np.abs(denom) < eps, eps, denom)
    out = np.stack([1.0 - v_in - w_in, v_in, w_in], axis=-1)

    def put(mask, bary):
        nonlocal out
        out = np.where(mask[..., None], bary, out)

    # edge regions (later assignments are the more specific vertex regions)
    t_bc = (d4 - d3) / np.where(np.abs((d4 - d3) + (d5 - d6)) < eps, eps, (d4 - d3) + (d5 - d6))
    put((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), np.stack([0 * t_bc, 1 - t_bc, t_bc], -1))
    t_ac = d2 / np.where(np.abs(d2 - d6) < eps, eps, d2 - d6)
    put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.stack([1 - t_ac, 0 * t_ac, t_ac], -1))
    t_ab = d1 / np.where(np.abs(d1 - d3) < eps, eps, d1 - d3)
    put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.stack([1 - t_ab, t_ab, 0 * t_ab], -1))
    one, zero = np.ones_like(d1), np.zeros_like(d1)
    put((d6 >= 0) & (d5 <= d6), np.stack([zero, zero, one], -1))
    put((d3 >= 0) & (d4 <= d3), np.stack([zero, one, zero], -1))
    put((d1 <= 0) & (d2 <= 0), np.stack([one, zero, zero], -1))
    return out
