"""A reference ARKit-rigged face read at run time, and its correspondence to a psfa topology.

psfa ships no ARKit geometry. A user (or a test) points at a folder or zip of OBJ meshes, one per
ARKit blendshape at weight 1 plus ``Neutral.obj`` (e.g. the ARKit reference face of the shared test
data); :func:`load_reference_face` reads it, and :func:`correspondence` maps its displacement fields
onto a topology, for measuring the rig (round trips) and for driving the reference face with solved
weights (``psfa render --mode arkit``). Nothing of it is cached on disk or written into outputs other
than the frames a user renders.

Correspondence (computed here, from the two neutral meshes only):

1. the mouth and eye openings of both meshes (their boundary loops) are cut at their corners into
   upper and lower halves and matched by normalised arc length, and the nose tip, chin and the face
   sides are matched as single points (from ``ARKit_landmarks.txt`` beside the meshes: 68 points in the
   iBUG-68 order, or by geometry when it is absent);
2. a similarity transform and then a thin-plate-spline warp bring the reference onto the topology
   through those pairs;
3. each topology vertex takes the closest point of the warped reference surface (lip vertices only
   on their own lip, so that closed lips do not swap), as barycentric weights of a reference triangle.
Displacements are carried over with the similarity's rotation and scale.
"""

from __future__ import annotations

import logging
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse

from psfa.errors import UserError
from psfa.export.arkit import mesh as M
from psfa.export.arkit.names import ARKIT_NAMES
from psfa.topology import Topology

log = logging.getLogger(__name__)

#: iBUG-68 indices used as single-point correspondences: (face side right, chin, face side left, nose tip).
_IBUG = {"right_cheek": 0, "chin": 8, "left_cheek": 16, "nose_tip": 30}


class ReferenceFaceError(UserError):
    """The reference face cannot be read or used."""

    code = "invalid-reference-face"


@dataclass(frozen=True)
class ReferenceFace:
    """An ARKit face: neutral mesh and blendshape displacements (mm).

    Attributes:
        neutral: ``(V, 3)`` float64 mm, x to the subject's left, y up, z to the camera.
        triangles: ``(F, 3)`` int64.
        names: the blendshape names present, in :data:`ARKIT_NAMES` order.
        shapes: ``(K, V, 3)`` float64 displacements from ``neutral`` at weight 1.
        landmarks: ``(68,)`` vertex indices in the iBUG-68 order, or ``None``.
    """

    neutral: np.ndarray
    triangles: np.ndarray
    names: tuple[str, ...]
    shapes: np.ndarray
    landmarks: np.ndarray | None = None

    def dense_shapes(self) -> np.ndarray:
        """``(52, V, 3)`` in :data:`ARKIT_NAMES` order, zero for shapes the face lacks."""
        out = np.zeros((len(ARKIT_NAMES), *self.neutral.shape))
        for k, name in enumerate(self.names):
            out[ARKIT_NAMES.index(name)] = self.shapes[k]
        return out

    def vertices(self, weights: np.ndarray) -> np.ndarray:
        """``(T, 52)`` ARKit weights -> ``(T, V, 3)`` positions of this face (linear blendshapes)."""
        w = np.asarray(weights, np.float64)
        idx = [ARKIT_NAMES.index(n) for n in self.names]
        return self.neutral[None] + np.einsum("tk,kvc->tvc", w[:, idx], self.shapes, optimize=True)


def _parse_obj(text: str, what: str) -> tuple[np.ndarray, np.ndarray]:
    verts: list[list[float]] = []
    faces: list[list[int]] = []
    for line in text.splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(x.split("/")[0]) - 1 for x in parts[1:]]
            faces.extend([idx[0], idx[i], idx[i + 1]] for i in range(1, len(idx) - 1))
    if not verts or not faces:
        raise ReferenceFaceError(f"{what}: no vertices or faces")
    return np.asarray(verts, np.float64), np.asarray(faces, np.int64)


def _read_members(path: Path) -> dict[str, str]:
    """OBJ file stem -> text, from a folder of OBJs, a zip of them, or a folder holding such a zip."""
    if path.is_dir():
        objs = sorted(path.rglob("*.obj"))
        if objs:
            return {p.stem: p.read_text(encoding="utf-8") for p in objs}
        zips = sorted(path.glob("*.zip"))
        if not zips:
            raise ReferenceFaceError(f"{path}: no OBJ meshes or zip of them")
        path = zips[0]
    try:
        with zipfile.ZipFile(path) as z:
            return {Path(n).stem: z.read(n).decode("utf-8") for n in z.namelist() if n.lower().endswith(".obj")}
    except (zipfile.BadZipFile, OSError, UnicodeDecodeError) as exc:
        raise ReferenceFaceError(f"{path}: cannot read the reference face ({exc})") from exc


def load_reference_face(path: Path | str) -> ReferenceFace:
    """Read an ARKit face: ``Neutral.obj`` and one OBJ per blendshape (names as in ARKit), same topology.

    ``path``: a folder of OBJs, a zip of them, or a folder holding such a zip (and optionally
    ``ARKit_landmarks.txt``, 68 vertex indices). Units in metres are converted to mm.
    """
    path = Path(path)
    if not path.exists():
        raise ReferenceFaceError(f"{path}: no such file or folder")
    members = _read_members(path)
    if "Neutral" not in members:
        raise ReferenceFaceError(f"{path}: no Neutral.obj among {len(members)} meshes")
    neutral, tri = _parse_obj(members["Neutral"], "Neutral.obj")
    names, shapes = [], []
    for name in ARKIT_NAMES:
        if name not in members:
            continue
        v, _ = _parse_obj(members[name], f"{name}.obj")
        if v.shape != neutral.shape:
            raise ReferenceFaceError(f"{name}.obj has {len(v)} vertices, Neutral.obj {len(neutral)}")
        names.append(name)
        shapes.append(v - neutral)
    if not names:
        raise ReferenceFaceError(f"{path}: no mesh is named after an ARKit blendshape")
    scale = 1000.0 if np.ptp(neutral, axis=0).max() < 2.0 else 1.0  # metres -> mm
    landmarks = None
    folder = path if path.is_dir() else path.parent
    lm_file = folder / "ARKit_landmarks.txt"
    if lm_file.is_file():
        lm = np.asarray([int(x) for x in lm_file.read_text().split()], np.int64)
        if len(lm) == 68 and lm.min() >= 0 and lm.max() < len(neutral):
            landmarks = lm
    log.info("reference face %s: %d vertices, %d shapes", path, len(neutral), len(names))
    return ReferenceFace(neutral=neutral * scale, triangles=tri, names=tuple(names),
                         shapes=np.stack(shapes) * scale, landmarks=landmarks)


def _loop_parts(points: np.ndarray, loop: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Upper and lower halves (corner to corner, right to left) of an opening's loop."""
    a, b = int(loop[np.argmin(points[loop, 0])]), int(loop[np.argmax(points[loop, 0])])
    return M.split_loop(loop, points, a, b)


def _arc(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points[path], axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    return s / max(s[-1], 1e-12)


def _sample_path(points: np.ndarray, path: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points at arc parameters ``t`` along ``path``: (index a, index b, fraction) of the edge."""
    s = _arc(points, path)
    j = np.clip(np.searchsorted(s, t, side="right") - 1, 0, len(path) - 2)
    frac = (t - s[j]) / np.maximum(s[j + 1] - s[j], 1e-12)
    return path[j], path[j + 1], np.clip(frac, 0.0, 1.0)


def _openings(points: np.ndarray, triangles: np.ndarray, nose_y: float) -> dict[str, np.ndarray]:
    """The mouth and eye loops of a face mesh (the outer rim is the longest loop)."""
    loops = M.boundary_loops(triangles)
    loops.sort(key=lambda lp: -np.linalg.norm(points[lp] - points[lp].mean(0), axis=1).max())
    inner = loops[1:]
    out = {}
    for lp in inner:
        c = points[lp].mean(0)
        if c[1] < nose_y:
            out["mouth"] = lp
        elif c[0] > 0:
            out["eye_left"] = lp
        else:
            out["eye_right"] = lp
    if set(out) != {"mouth", "eye_left", "eye_right"}:
        raise ReferenceFaceError("a face mesh needs a mouth opening and two eye openings")
    return out


def _umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity ``dst ~ s R src + t``: returns ``s, R (3, 3), t (3,)``."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    a, b = src - mu_s, dst - mu_d
    u, sig, vt = np.linalg.svd(b.T @ a / len(src))
    d = np.eye(3)
    if np.linalg.det(u @ vt) < 0:
        d[2, 2] = -1
    r = u @ d @ vt
    s = float(np.trace(np.diag(sig) @ d) / (a**2).sum(1).mean())
    return s, r, mu_d - s * r @ mu_s


@dataclass(frozen=True)
class Correspondence:
    """A linear map from reference-face displacements to a topology's vertices.

    Attributes:
        matrix: ``(N, V)`` sparse barycentric weights (three per row).
        rotation, scale: of the similarity reference -> topology (applied to displacement vectors).
        warped: ``(V, 3)`` the reference neutral after the warp (topology frame), for inspection.
        fit_mm: mean distance (mm) between matched control points after the warp.
    """

    matrix: scipy.sparse.csr_matrix
    rotation: np.ndarray
    scale: float
    warped: np.ndarray
    fit_mm: float

    def map_displacements(self, displacements: np.ndarray) -> np.ndarray:
        """``(..., V, 3)`` reference displacements -> ``(..., N, 3)`` on the topology."""
        d = np.asarray(displacements, np.float64)
        lead = d.shape[:-2]
        flat = d.reshape(-1, d.shape[-2], 3)
        out = np.stack([self.matrix @ x for x in flat]) @ (self.scale * self.rotation).T
        return out.reshape(*lead, self.matrix.shape[0], 3)


def correspondence(face: ReferenceFace, topology: Topology, neutral: np.ndarray | None = None) -> Correspondence:
    """Map ``face`` onto ``topology`` (its template, or ``neutral (N, 3)``); see the module docstring."""
    ours = np.asarray(topology.template if neutral is None else neutral, np.float64)
    ref = face.neutral
    mark = topology.landmarks
    # single points
    if face.landmarks is not None:
        ref_pts = {k: ref[face.landmarks[i]] for k, i in _IBUG.items()}
    else:
        nose = ref[np.argmax(ref[:, 2])]
        ref_pts = {"nose_tip": nose}
    pairs_ref = [ref_pts[k] for k in ref_pts if k in mark]
    pairs_our = [ours[mark[k]] for k in ref_pts if k in mark]
    # openings, matched by arc length on each half
    ref_open = _openings(ref, face.triangles, ref_pts["nose_tip"][1])
    our_open = _openings(ours, topology.triangles, ours[mark["nose_tip"], 1])
    loop_match: dict[int, np.ndarray] = {}  # our loop vertex -> its point on the reference loop
    for key in ("mouth", "eye_left", "eye_right"):
        for our_half, ref_half in zip(_loop_parts(ours, our_open[key]), _loop_parts(ref, ref_open[key])):
            t = _arc(ours, our_half)
            a, b, frac = _sample_path(ref, ref_half, t)
            for v, ia, ib, fr in zip(our_half, a, b, frac):
                loop_match[int(v)] = np.array([ia, ib, fr])
                pairs_ref.append(ref[ia] * (1 - fr) + ref[ib] * fr)
                pairs_our.append(ours[v])
    src, dst = np.asarray(pairs_ref), np.asarray(pairs_our)
    s, rot, trans = _umeyama(src, dst)
    ref_sim = ref @ (s * rot).T + trans
    src_sim = src @ (s * rot).T + trans
    from scipy.interpolate import RBFInterpolator

    warp = RBFInterpolator(src_sim, dst - src_sim, kernel="thin_plate_spline", smoothing=1.0)
    warped = ref_sim + warp(ref_sim)
    fit = float(np.linalg.norm(src_sim + warp(src_sim) - dst, axis=1).mean())
    # lip sides on both meshes (graph distance to each half of the mouth loop)
    ref_side = _lip_side(warped, face.triangles, *_loop_parts(ref, ref_open["mouth"]))
    our_side = _lip_side(ours, topology.triangles, *_loop_parts(ours, our_open["mouth"]))
    tri_side = ref_side[face.triangles]  # (F, 3) in {-1, 0, 1}
    allow_up = ~(tri_side == -1).any(axis=1)
    allow_lo = ~(tri_side == 1).any(axis=1)
    n = len(ours)
    rows, cols, vals = [], [], []
    free = np.array([v for v in range(n) if v not in loop_match], np.int64)
    for side, allow in ((1, allow_up), (-1, allow_lo), (0, None)):
        q = free[our_side[free] == side]
        if not q.size:
            continue
        mask = None if allow is None else np.broadcast_to(allow, (len(q), len(allow)))
        tri_idx, bary = M.closest_on_triangles(ours[q], warped, face.triangles, allowed=mask)
        corners = face.triangles[tri_idx]
        rows.append(np.repeat(q, 3))
        cols.append(corners.reshape(-1))
        vals.append(bary.reshape(-1))
    for v, (ia, ib, fr) in loop_match.items():
        rows.append(np.array([v, v]))
        cols.append(np.array([int(ia), int(ib)]))
        vals.append(np.array([1 - fr, fr]))
    matrix = scipy.sparse.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                                     shape=(n, len(ref)))
    log.info("reference correspondence: control fit %.2f mm, scale %.3f", fit, s)
    return Correspondence(matrix=matrix, rotation=rot, scale=s, warped=warped, fit_mm=fit)


def _lip_side(points: np.ndarray, triangles: np.ndarray, upper: np.ndarray, lower: np.ndarray,
              reach_mm: float = 25.0) -> np.ndarray:
    """``(V,)`` +1 near the upper lip, -1 near the lower lip, 0 elsewhere (and at the corners)."""
    du = M.graph_distance(points, triangles, upper[1:-1])
    dl = M.graph_distance(points, triangles, lower[1:-1])
    side = np.where(du < dl, 1, -1)
    side[np.minimum(du, dl) > reach_mm] = 0
    side[np.r_[upper[[0, -1]]]] = 0
    return side.astype(np.int64)


def reference_lip_gap(face: ReferenceFace, vertices: np.ndarray) -> np.ndarray:
    """Inner-lip gap (mm) of a reference face: upper minus lower y of the middle vertices of the two
    halves of its mouth opening. ``vertices``: ``(T, V, 3)``; returns ``(T,)``."""
    nose_y = float(face.neutral[np.argmax(face.neutral[:, 2]), 1])
    mouth = _openings(face.neutral, face.triangles, nose_y)["mouth"]
    upper, lower = _loop_parts(face.neutral, mouth)
    up = upper[np.argmin(np.abs(face.neutral[upper, 0]))]
    lo = lower[np.argmin(np.abs(face.neutral[lower, 0]))]
    return np.asarray(vertices)[:, up, 1] - np.asarray(vertices)[:, lo, 1]
