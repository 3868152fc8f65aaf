"""In-house mesh hierarchy for SpiralNet++: quadric edge collapse, sparse down/up transforms, spirals.

Downsampling follows the usual COMA / SpiralNet++ recipe, written here from the textbook algorithm
(Garland & Heckbert quadric error metrics): every vertex carries the sum of the plane quadrics of its
faces; the edge whose collapse onto one of its two end points costs least is collapsed first, until a
quarter of the vertices remain. Because every collapse keeps an existing vertex, the down transform
is a selection matrix ``D (M, N)``; the up transform ``U (N, M)`` puts every fine vertex at barycentric
coordinates of its closest coarse triangle.

Spirals (SpiralNet++): for each vertex, the vertex itself, then its 1-ring, 2-ring, ... each ring
ordered counter-clockwise around the vertex normal starting from the direction closest to the global
+x axis, truncated (or cyclically repeated on very small meshes) to a fixed length.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np

from psfa.geometry import vertex_normals


@dataclass(frozen=True)
class MeshLevel:
    """One level of the hierarchy.

    Attributes:
        vertices: ``(N_l, 3)`` float positions.
        triangles: ``(F_l, 3)`` int64.
        spirals: ``(N_l, L)`` int64 spiral indices.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    spirals: np.ndarray

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])


@dataclass(frozen=True)
class MeshHierarchy:
    """Levels 0..K and the transforms between them.

    Attributes:
        levels: ``K + 1`` mesh levels, level 0 the input topology.
        down: ``K`` arrays ``(N_{l+1},)`` int64: the fine vertex each coarse vertex keeps (D as a selection).
        up: ``K`` tuples ``(rows, cols, values)`` of the sparse ``U_l (N_l, N_{l+1})``.
    """

    levels: list[MeshLevel]
    down: list[np.ndarray]
    up: list[tuple[np.ndarray, np.ndarray, np.ndarray]]

    def down_matrix(self, level: int) -> np.ndarray:
        """Dense ``(N_{l+1}, N_l)`` selection matrix (for tests and inspection)."""
        keep = self.down[level]
        d = np.zeros((len(keep), self.levels[level].num_vertices))
        d[np.arange(len(keep)), keep] = 1.0
        return d

    def up_matrix(self, level: int) -> np.ndarray:
        """Dense ``(N_l, N_{l+1})`` barycentric up-sampling matrix."""
        rows, cols, vals = self.up[level]
        u = np.zeros((self.levels[level].num_vertices, self.levels[level + 1].num_vertices))
        np.add.at(u, (rows, cols), vals)
        return u


def _face_quadrics(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-vertex sum of the plane quadrics ``(N, 4, 4)`` of adjacent faces (area-weighted)."""
    v = vertices[triangles]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    area = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.maximum(area, 1e-12)
    d = -(n * v[:, 0]).sum(axis=1, keepdims=True)
    p = np.concatenate([n, d], axis=1)  # (F, 4)
    k = p[:, :, None] * p[:, None, :] * area[:, :, None]
    q = np.zeros((len(vertices), 4, 4))
    for c in range(3):
        np.add.at(q, triangles[:, c], k)
    return q


def _cost(q: np.ndarray, x: np.ndarray) -> float:
    h = np.append(x, 1.0)
    return float(h @ q @ h)


def quadric_decimate(vertices: np.ndarray, triangles: np.ndarray, target: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Collapse edges by quadric error until ``target`` vertices remain.

    Args:
        vertices: ``(N, 3)``; triangles: ``(F, 3)``.
        target: number of vertices to keep (at least 1).
    Returns:
        ``keep (M,)`` sorted int64 indices of surviving vertices, the ``(F', 3)`` triangles of the
        coarse mesh and its ``(E', 2)`` edges (the collapsed edge graph, which stays connected where
        thin strips lose their triangles), both re-indexed into ``0..M-1``.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    n = len(vertices)
    target = max(1, min(target, n))
    q = _face_quadrics(vertices, triangles)
    faces = [list(t) for t in np.asarray(triangles)]
    face_alive = [True] * len(faces)
    vert_faces: list[set[int]] = [set() for _ in range(n)]
    neighbours: list[set[int]] = [set() for _ in range(n)]
    for f, (a, b, c) in enumerate(faces):
        for x in (a, b, c):
            vert_faces[x].add(f)
        neighbours[a] |= {b, c}
        neighbours[b] |= {a, c}
        neighbours[c] |= {a, b}
    alive = np.ones(n, dtype=bool)
    version = np.zeros(n, dtype=np.int64)
    heap: list[tuple[float, int, int, int, int, int]] = []

    def push(a: int, b: int) -> None:
        qq = q[a] + q[b]
        ca, cb = _cost(qq, vertices[a]), _cost(qq, vertices[b])
        keep, drop = (a, b) if (ca, a) <= (cb, b) else (b, a)
        heapq.heappush(heap, (min(ca, cb), keep, drop, int(version[a]), int(version[b]), a))

    for a in range(n):
        for b in neighbours[a]:
            if a < b:
                push(a, b)
    remaining = n
    while remaining > target and heap:
        _, keep, drop, va, vb, a = heapq.heappop(heap)
        b = drop if a == keep else keep
        if not (alive[keep] and alive[drop]) or version[a] != va or version[b] != vb:
            continue
        alive[drop] = False
        remaining -= 1
        q[keep] += q[drop]
        for f in vert_faces[drop]:
            if not face_alive[f]:
                continue
            tri = [keep if x == drop else x for x in faces[f]]
            faces[f] = tri
            if len(set(tri)) < 3:
                face_alive[f] = False
                for x in set(tri):
                    vert_faces[x].discard(f)
            else:
                vert_faces[keep].add(f)
        vert_faces[drop] = set()
        for nb in neighbours[drop]:
            neighbours[nb].discard(drop)
            if nb != keep:
                neighbours[nb].add(keep)
                neighbours[keep].add(nb)
        neighbours[keep].discard(drop)
        neighbours[drop] = set()
        version[keep] += 1
        for nb in neighbours[keep]:
            push(keep, nb)
    if remaining > target:  # disconnected leftovers: drop the ones with the fewest neighbours
        order = sorted(np.flatnonzero(alive), key=lambda v: (len(neighbours[v]), v))
        for v in order[: remaining - target]:
            alive[v] = False
    keep_idx = np.flatnonzero(alive)
    remap = -np.ones(n, dtype=np.int64)
    remap[keep_idx] = np.arange(len(keep_idx))
    tris = [faces[f] for f in range(len(faces)) if face_alive[f]]
    tris_arr = remap[np.asarray(tris, dtype=np.int64)] if tris else np.zeros((0, 3), dtype=np.int64)
    tris_arr = tris_arr[(tris_arr >= 0).all(axis=1)]
    if len(tris_arr):
        tris_arr = np.unique(tris_arr, axis=0)
    edges = sorted({(int(remap[a]), int(remap[b])) for a in keep_idx for b in neighbours[a]
                    if alive[b] and remap[a] < remap[b]})
    edges_arr = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    return keep_idx.astype(np.int64), tris_arr, edges_arr


def _barycentric_up(fine: np.ndarray, coarse: np.ndarray, coarse_tris: np.ndarray, keep: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sparse ``U (N_fine, N_coarse)``: kept vertices copy themselves, others take the barycentric
    weights of the closest point on the closest coarse triangle (nearest coarse vertex if none)."""
    n = len(fine)
    kept = -np.ones(n, dtype=np.int64)
    kept[keep] = np.arange(len(keep))
    rows, cols, vals = [], [], []
    if len(coarse_tris):
        t = coarse[coarse_tris]  # (F, 3, 3)
        e0, e1 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        a, b, c = (e0 * e0).sum(1), (e0 * e1).sum(1), (e1 * e1).sum(1)
        det = a * c - b * b
        ok = np.abs(det) > 1e-12
    for v in range(n):
        if kept[v] >= 0:
            rows.append(v)
            cols.append(int(kept[v]))
            vals.append(1.0)
            continue
        p = fine[v]
        if not len(coarse_tris):
            rows.append(v)
            cols.append(int(np.argmin(np.linalg.norm(coarse - p, axis=1))))
            vals.append(1.0)
            continue
        d = p - t[:, 0]
        r0, r1 = (e0 * d).sum(1), (e1 * d).sum(1)
        safe = np.where(ok, det, 1.0)
        u = np.where(ok, (c * r0 - b * r1) / safe, 0.0)
        w2 = np.where(ok, (a * r1 - b * r0) / safe, 0.0)
        w = np.stack([1.0 - u - w2, u, w2], axis=1).clip(0.0, None)
        w /= np.maximum(w.sum(1, keepdims=True), 1e-12)
        dist = np.linalg.norm((w[:, :, None] * t).sum(1) - p, axis=1)
        f = int(np.argmin(dist))
        for k in range(3):
            rows.append(v)
            cols.append(int(coarse_tris[f, k]))
            vals.append(float(w[f, k]))
    return np.asarray(rows, np.int64), np.asarray(cols, np.int64), np.asarray(vals, np.float32)


def spiral_indices(vertices: np.ndarray, triangles: np.ndarray, length: int, edges: np.ndarray | None = None
                   ) -> np.ndarray:
    """SpiralNet++ spirals ``(N, length)`` int64 (see module docstring).

    Rings come from ``edges (E, 2)`` when given, else from the triangles' edges.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    n = len(vertices)
    nbrs: list[set[int]] = [set() for _ in range(n)]
    if edges is None:
        t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    for a, b in np.asarray(edges, dtype=np.int64):
        nbrs[a].add(b)
        nbrs[b].add(a)
    normals = vertex_normals(vertices, np.asarray(triangles, dtype=np.int64))
    out = np.zeros((n, length), dtype=np.int64)
    for v in range(n):
        nv = normals[v]
        ref = np.array([1.0, 0.0, 0.0]) - nv * nv[0]
        if np.linalg.norm(ref) < 1e-3:
            ref = np.array([0.0, 1.0, 0.0]) - nv * nv[1]
        ref /= np.linalg.norm(ref)
        side = np.cross(nv, ref)
        seq = [v]
        seen = {v}
        ring = [v]
        while len(seq) < length:
            nxt = sorted({u for r in ring for u in nbrs[r]} - seen)
            if not nxt:
                break
            d = vertices[nxt] - vertices[v]
            ang = np.mod(np.arctan2(d @ side, d @ ref), 2 * np.pi)
            nxt = [nxt[k] for k in np.lexsort((np.asarray(nxt), ang))]
            seq.extend(nxt)
            seen.update(nxt)
            ring = nxt
        base = seq[:length]
        seq = list(base)
        while len(seq) < length:  # tiny mesh or isolated vertex: repeat the spiral cyclically
            seq.append(base[len(seq) % len(base)])
        out[v] = seq
    return out


def build_hierarchy(vertices: np.ndarray, triangles: np.ndarray, factors: tuple[int, ...], spiral_length: int
                    ) -> MeshHierarchy:
    """Levels with spirals, downsampling by ``factors[l]`` between level l and l+1.

    For the paper's encoders (3 layers, each followed by downsampling by 4) pass ``factors=(4, 4, 4)``;
    the mediapipe468 topology then gives 468 -> 117 -> 30 -> 8 vertices.
    """
    verts = np.asarray(vertices, dtype=np.float64)
    tris = np.asarray(triangles, dtype=np.int64)
    levels = [MeshLevel(verts.astype(np.float32), tris, spiral_indices(verts, tris, spiral_length))]
    down, up = [], []
    for f in factors:
        target = max(1, int(np.ceil(len(verts) / f)))
        keep, ctris, cedges = quadric_decimate(verts, tris, target)
        coarse = verts[keep]
        down.append(keep)
        up.append(_barycentric_up(verts, coarse, ctris, keep))
        verts, tris = coarse, ctris
        levels.append(MeshLevel(verts.astype(np.float32), tris,
                                spiral_indices(verts, tris, spiral_length, edges=cedges)))
    return MeshHierarchy(levels=levels, down=down, up=up)
