"""Features of a symmetric neutral mesh that the ARKit shape builders share, and the field tools they
build shapes with: handles -> smoothest displacement field, jaw-weighted rigid motion (see
:mod:`psfa.export.arkit.rig` for the method)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from dataclasses import field as dc_field

import numpy as np
import scipy.sparse.linalg
from numpy.typing import ArrayLike

from psfa.export.arkit import mesh as M
from psfa.topology import Topology, TopologyError

LANDMARKS_NEEDED = ("nose_tip", "chin", "mouth_left", "mouth_right", "upper_lip_inner", "lower_lip_inner",
                     "upper_lip_outer", "lower_lip_outer", "left_eye_outer", "left_eye_inner", "right_eye_outer",
                     "right_eye_inner", "left_cheek", "right_cheek")


@dataclass
class Face:
    """Features of a symmetric neutral mesh the shape builders share (built once per basis)."""

    p: np.ndarray
    tri: np.ndarray
    lap: scipy.sparse.csr_matrix
    mirror: np.ndarray
    corner_l: int
    corner_r: int
    upper_inner: np.ndarray
    lower_inner: np.ndarray
    upper_outer: np.ndarray
    lower_outer: np.ndarray
    lips: np.ndarray
    lid_upper: np.ndarray  # left eye
    lid_lower: np.ndarray
    brow_l: np.ndarray
    mark: dict[str, int]
    jaw_w: np.ndarray = dc_field(default_factory=lambda: np.zeros(0))

    @property
    def n(self) -> int:
        return len(self.p)

    @property
    def half_width(self) -> float:
        return 0.5 * float(self.p[self.corner_l, 0] - self.p[self.corner_r, 0])

    def side_l(self, idx: np.ndarray) -> np.ndarray:
        """Weight in [0, 1] of vertices ``idx`` belonging to the left half of the mouth (1 at the left
        corner, 0.5 at the centre, 0 at the right corner; left + right = 1)."""
        x = self.p[idx, 0]
        return M.smoothstep((x + self.half_width) / (2 * self.half_width))

    def corner_taper(self, idx: np.ndarray, power: float = 4.0) -> np.ndarray:
        """1 at the lip centre falling to 0 at the corners."""
        return np.clip(1.0 - (np.abs(self.p[idx, 0]) / self.half_width) ** power, 0.0, 1.0)

    def within(self, sources: np.ndarray, reach: float) -> np.ndarray:
        """Mask of vertices closer than ``reach`` mm along the surface to any of ``sources``."""
        return M.graph_distance(self.p, self.tri, sources) < reach


def features(topology: Topology, neutral: np.ndarray) -> Face:
    missing = [k for k in LANDMARKS_NEEDED if k not in topology.landmarks]
    if missing:
        raise TopologyError(f"topology {topology.name!r} lacks the landmarks {missing} the ARKit rig needs")
    if "eyebrows" not in topology.regions:
        raise TopologyError(f"topology {topology.name!r} has no 'eyebrows' region (the ARKit rig needs one)")
    mark = dict(topology.landmarks)
    mirror = M.mirror_map(topology.template)  # a property of the topology: a subject's face may be lopsided
    p = M.symmetrize(neutral, mirror)
    tri = np.asarray(topology.triangles, np.int64)
    loops = M.boundary_loops(tri)
    mouth = M.loop_containing(loops, [mark["upper_lip_inner"], mark["lower_lip_inner"]], "inner lip")
    corner_l, corner_r = int(mouth[np.argmax(p[mouth, 0])]), int(mouth[np.argmin(p[mouth, 0])])
    upper_inner, lower_inner = M.split_loop(mouth, p, corner_l, corner_r)
    # outer lip contour: above / below the inner mouth line at the same x
    outer = np.setdiff1d(topology.regions["lips_outer"], mouth)
    order = np.argsort(p[mouth, 0])
    inner_y = np.interp(p[outer, 0], p[mouth[order], 0], p[mouth[order], 1])
    upper_outer, lower_outer = outer[p[outer, 1] > inner_y], outer[p[outer, 1] <= inner_y]
    eye_l = [lp for lp in loops if p[lp, 0].mean() > 5.0 and p[lp, 1].mean() > p[mark["nose_tip"], 1]]
    if not eye_l:
        raise TopologyError(f"topology {topology.name!r}: no left eye opening among the mesh's boundary loops")
    eye = eye_l[0]
    inner_c, outer_c = int(eye[np.argmin(p[eye, 0])]), int(eye[np.argmax(p[eye, 0])])
    lid_upper, lid_lower = M.split_loop(eye, p, inner_c, outer_c)
    brows = topology.regions["eyebrows"]
    face = Face(p=p, tri=tri, lap=M.laplacian(p, tri), mirror=mirror, corner_l=corner_l, corner_r=corner_r,
                 upper_inner=upper_inner[1:-1], lower_inner=lower_inner[1:-1], upper_outer=upper_outer,
                 lower_outer=lower_outer, lips=np.asarray(topology.regions["lips"]), lid_upper=lid_upper[1:-1],
                 lid_lower=lid_lower[1:-1], brow_l=brows[p[brows, 0] > 0], mark=mark)
    face.jaw_w = jaw_weight(face)
    return face


def jaw_weight(f: Face) -> np.ndarray:
    """``(N,)`` how much of the mandible's motion each vertex follows: a harmonic blend between 1 (lower
    lip, chin, jaw line below the lower lip) and 0 (upper lip, and everything above the nose tip level
    or above the corners' level beside the nose)."""
    p = f.p
    y_low = p[f.mark["lower_lip_outer"], 1]
    y_corner = p[f.corner_l, 1]
    y_nose = p[f.mark["nose_tip"], 1]
    one = np.union1d(np.union1d(f.lower_inner, f.lower_outer), np.flatnonzero(p[:, 1] < y_low - 4.0))
    zero = np.union1d(np.union1d(f.upper_inner, f.upper_outer),
                      np.flatnonzero(p[:, 1] > 0.5 * (y_corner + y_nose)))
    zero = np.setdiff1d(zero, one)
    fixed = np.r_[one, zero]
    values = np.r_[np.ones(len(one)), np.zeros(len(zero))]
    # harmonic (not biharmonic) so that the weight stays within [0, 1]
    lap = f.lap
    n = f.n
    free = np.setdiff1d(np.arange(n), fixed)
    w = np.zeros(n)
    w[fixed] = values
    a = lap[free][:, free]
    w[free] = scipy.sparse.linalg.spsolve(a.tocsc(), -(lap[free][:, fixed] @ values))
    return np.clip(w, 0.0, 1.0)


def field(f: Face, handles: Sequence[tuple[np.ndarray, ArrayLike]], reach: float,
           pinned: np.ndarray | None = None) -> np.ndarray:
    """Smoothest field through the handles, zero beyond ``reach`` mm and on ``pinned`` vertices.

    Args:
        handles: ``(indices (H,), displacement (H, 3) or (3,))`` pairs; later ones win on overlaps.
    """
    values = np.zeros((f.n, 3))
    idx = []
    for where, disp in handles:
        where = np.asarray(where, np.int64)
        values[where] = np.broadcast_to(np.asarray(disp, np.float64), (len(where), 3))
        idx.append(where)
    handle = np.unique(np.concatenate(idx))
    zero = ~f.within(handle, reach)
    if pinned is not None:
        zero[pinned] = True
    zero[handle] = False
    fixed = np.r_[handle, np.flatnonzero(zero)]
    return M.biharmonic(f.lap, fixed, values[fixed])


def rigid(f: Face, rotation: np.ndarray, pivot: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Jaw-weighted rigid motion: ``w * (R (p - c) + c + t - p)``."""
    rel = f.p - pivot
    moved = rel @ rotation.T + pivot + translation
    return f.jaw_w[:, None] * (moved - f.p)


def lip_sets(f: Face) -> dict[str, np.ndarray]:
    """Vertex sets of the lips and of the skin just above the upper lip / below the lower lip."""
    p, mark = f.p, f.mark
    upper = np.union1d(f.upper_inner, f.upper_outer)
    lower = np.union1d(f.lower_inner, f.lower_outer)
    y_uo, y_lo = p[mark["upper_lip_outer"], 1], p[mark["lower_lip_outer"], 1]
    hw = f.half_width
    above = np.flatnonzero((p[:, 1] > y_uo + 1.0) & (p[:, 1] < y_uo + 10.0) & (np.abs(p[:, 0]) < 0.6 * hw))
    above = np.setdiff1d(above, upper)
    chin = np.flatnonzero((p[:, 1] < y_lo - 6.0) & (p[:, 1] > p[mark["chin"], 1] + 8.0) & (np.abs(p[:, 0]) < 0.5 * hw))
    chin_side = np.flatnonzero((p[:, 1] < y_lo - 4.0) & (p[:, 1] > p[mark["chin"], 1] + 5.0)
                               & (p[:, 0] > 0.2 * hw) & (p[:, 0] < 1.3 * hw))
    return {"ui": f.upper_inner, "li": f.lower_inner, "uo": f.upper_outer, "lo": f.lower_outer,
            "upper": upper, "lower": lower, "above": above, "chin": chin, "chin_left": chin_side,
            "lips": np.union1d(upper, lower), "corners": np.array([f.corner_l, f.corner_r])}


def vec(idx: np.ndarray, v, weight) -> np.ndarray:
    """``(len(idx), 3)``: the vector ``v`` times a per-vertex (or scalar) weight."""
    w = np.broadcast_to(np.asarray(weight, np.float64), (len(idx),))
    return np.asarray(v, np.float64)[None, :] * w[:, None]


def nearest(points: np.ndarray, target: np.ndarray, k: int = 1) -> np.ndarray:
    return np.argsort(np.linalg.norm(points - target, axis=1))[:k]
