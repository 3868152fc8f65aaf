"""Per-frame ARKit weights from displacements: bounded least squares with temporal and symmetry priors.

For a clip of ``T`` frames with displacements ``d_t`` (mm) and the basis ``B`` (``52 x 3N``), the
weights ``W`` (``T x 52``) minimise, subject to ``0 <= w_tk <= 1``::

    sum_t 1/2 ||M^1/2 (d_t - B^T w_t)||^2                       data, mm^2 (M: per-vertex weights)
    + lambda_t / 2 sum_t sum_k g_k (w_tk - w_t-1,k)^2           smoothness: each shape's mesh motion
    + lambda_s / 2 sum_t sum_(l,r) g_l (w_tl - w_tr)^2          left/right symmetry of paired shapes
    + mu sum_t sum_k c_k g_k w_tk                               sparsity (w >= 0, so an L1 norm)

where ``g_k = ||M^1/2 b_k||^2`` is the energy of shape ``k``; so every prior is in mm^2 too, and
``mu c_k`` reads as a weight threshold: alone, shape ``k`` turns on once the best weight for it
exceeds it (``c_k``: :data:`SPEECH_FIRST` by default). ``M`` weights the lips and the depth axis
(:class:`SolverConfig`). Six unbounded rigid modes (:func:`rigid_modes`) are solved alongside and
dropped from the output. In the variables ``v_k = sqrt(g_k) w_k`` the Hessian is ``A (x) I_T + lambda_t I_K (x) L_T``
with ``A`` (``K x K``) the unit-diagonal Gram matrix plus the symmetry term and ``L_T`` the path
Laplacian over time. Both factors diagonalise in closed form: ``A = Q diag(a) Q^T`` once per basis and
``L_T`` by the orthonormal DCT-II (its eigenvectors). ADMM (over-relaxed) splits the box constraint
off, so each iteration is two ``T x K x K`` products, two DCTs along time and a clip; there is no
per-frame loop (the loop runs in float32). Shapes with zero energy (``tongueOut``) are fixed at 0.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.fft

from psfa.errors import UserError
from psfa.export.arkit.names import ARKIT_NAMES, INDEX, NUM_SHAPES, mirror_pairs
from psfa.export.arkit.rig import ArkitBasis

log = logging.getLogger(__name__)

#: Pairs the symmetry prior ties together: bilateral shapes (both smile corners), and conjugate gaze
#: (the left eye looking in moves with the right eye looking out). jawLeft/Right and mouthLeft/Right
#: are opposite motions and are not tied.
_UNTIED = ("jawLeft", "mouthLeft", "eyeLookInLeft", "eyeLookOutLeft")


def symmetry_pairs() -> list[tuple[int, int]]:
    """``(k, l)`` index pairs whose weights the symmetry prior pulls together."""
    pairs = [(a, b) for a, b in mirror_pairs() if ARKIT_NAMES[a] not in _UNTIED]
    pairs += [(INDEX["eyeLookInLeft"], INDEX["eyeLookOutRight"]), (INDEX["eyeLookOutLeft"], INDEX["eyeLookInRight"])]
    return pairs


#: The default per-shape sparsity factors, a speech-first prior: ``jawOpen`` costs nothing, and the
#: lip, cheek, nose and gaze shapes that can stand in for part of a jaw opening (or that tracking
#: noise around the eyes would wake) cost 16 times the base (a lone-shape threshold of 0.16).
SPEECH_FIRST: tuple[tuple[str, float], ...] = (("jawOpen", 0.0),) + tuple(
    (name, 16.0) for name in ARKIT_NAMES
    if name.startswith(("mouthLowerDown", "mouthUpperUp", "mouthShrug", "eyeLook", "eyeWide", "cheekSquint",
                        "noseSneer")))


@dataclass(frozen=True)
class SolverConfig:
    """Attributes:
        temporal: ``lambda_t``, smoothness of each shape's motion between frames (0: frames independent).
        symmetry: ``lambda_s``, pull of paired left/right weights together (0: off).
        sparsity: ``mu``, a weight threshold below which a lone shape stays off (0: off).
        ridge: tiny Tikhonov term on the scaled weights, for numerical safety.
        lips_weight: data weight of the lip vertices relative to the others (1: uniform).
        depth_weight: data weight of the z (depth) component relative to x and y; monocular tracking
            measures depth worst, so it counts less.
        shape_costs: ``(name, factor)`` pairs scaling ``sparsity`` per shape (others: 1); lower for the
            shapes speech drives first (``jawOpen``), higher for those a noisy mesh would wake.
        rigid: fit six unbounded rigid modes (three translations, three small rotations) beside the 52
            shapes and leave them out of the weights, so that head motion a tracker left in the
            displacements is not explained by brows and gaze; the residual still counts it.
        rho: ADMM penalty on the unit-diagonal scale (about the Gram matrix's middle eigenvalues).
        relaxation: ADMM over-relaxation in [1, 2).
        max_iterations: ADMM iteration cap; tolerance: stop when the constraint violation and the
            change of the clipped weights are both below it (weight units) in every frame.
        check_every: iterations between convergence checks.
    """

    temporal: float = 0.05
    symmetry: float = 0.02
    sparsity: float = 0.01
    ridge: float = 1e-4
    lips_weight: float = 4.0
    depth_weight: float = 0.3
    shape_costs: tuple[tuple[str, float], ...] = field(default_factory=lambda: SPEECH_FIRST)
    rigid: bool = True
    rho: float = 0.3
    relaxation: float = 1.6
    max_iterations: int = 400
    tolerance: float = 1e-3
    check_every: int = 10

    def __post_init__(self) -> None:
        for name in ("temporal", "symmetry", "sparsity", "ridge"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if min(self.lips_weight, self.rho, self.depth_weight) <= 0:
            raise ValueError("lips_weight, depth_weight and rho must be positive")
        bad = [n for n, f in self.shape_costs if n not in INDEX or f < 0]
        if bad:
            raise ValueError(f"shape_costs: unknown shape or negative factor for {bad}")
        if not 1.0 <= self.relaxation < 2.0:
            raise ValueError(f"relaxation must lie in [1, 2), got {self.relaxation}")
        if self.max_iterations < 1 or self.check_every < 1 or self.tolerance <= 0:
            raise ValueError("max_iterations, check_every and tolerance must be positive")


@dataclass(frozen=True)
class SolveResult:
    """Attributes:
        weights: ``(T, 52)`` float32 in [0, 1], :data:`~psfa.export.arkit.names.ARKIT_NAMES` order.
        residual_face_mm: ``(T,)`` mean per-vertex L2 distance (mm) between the input and the mesh the
            weights give, over the face vertices (eyes excluded).
        residual_lips_mm: ``(T,)`` the same over the lip vertices.
        rigid_mm: ``(T,)`` mean per-vertex size (mm) of the rigid motion the solver set aside (0 when
            ``config.rigid`` is off); it is part of the residuals.
        iterations: ADMM iterations run; converged: whether the tolerance was met.
        seconds: wall time of :meth:`ArkitSolver.solve`.
    """

    weights: np.ndarray
    residual_face_mm: np.ndarray
    residual_lips_mm: np.ndarray
    rigid_mm: np.ndarray
    iterations: int
    converged: bool
    seconds: float

    def summary(self) -> dict:
        """JSON-ready figures of the fit."""
        return {"frames": int(len(self.weights)), "residual_face_mm_mean": round(float(self.residual_face_mm.mean()), 4),
                "residual_face_mm_max": round(float(self.residual_face_mm.max()), 4),
                "residual_lips_mm_mean": round(float(self.residual_lips_mm.mean()), 4),
                "residual_lips_mm_max": round(float(self.residual_lips_mm.max()), 4),
                "rigid_mm_mean": round(float(self.rigid_mm.mean()), 4),
                "iterations": int(self.iterations), "converged": bool(self.converged)}


def rigid_modes(neutral: np.ndarray) -> np.ndarray:
    """``(6, N, 3)`` rigid motions of a mesh: 1 mm translations along x, y, z, and rotations of 0.01 rad
    about x, y, z through its centroid (about 1 mm at 10 cm)."""
    p = np.asarray(neutral, np.float64)
    rel = p - p.mean(axis=0)
    modes = [np.broadcast_to(e, p.shape) for e in np.eye(3)]
    modes += [0.01 * np.cross(e, rel) for e in np.eye(3)]
    return np.stack(modes)


class ArkitSolver:
    """Precomputed solver for one basis (build once per identity mesh, call :meth:`solve` per clip).

    Args:
        basis: the shapes, ``(52, N, 3)``.
        face: ``(F,)`` indices of the face vertices the residual is reported on (default: all).
        lips: ``(L,)`` indices of the lip vertices (weighted ``config.lips_weight`` in the fit).
    """

    def __init__(self, basis: ArkitBasis, face: np.ndarray | None = None, lips: np.ndarray | None = None,
                 config: SolverConfig | None = None) -> None:
        self.config = cfg = config or SolverConfig()
        self.basis = basis
        n = basis.num_vertices
        self._face = np.arange(n) if face is None else np.asarray(face, np.int64)
        self._lips = np.zeros(0, np.int64) if lips is None else np.asarray(lips, np.int64)
        vw = np.ones(n)
        vw[self._lips] = cfg.lips_weight
        self._sqrt_vw = (np.sqrt(vw)[:, None] * np.sqrt([1.0, 1.0, cfg.depth_weight])[None, :]).reshape(-1)  # (3N,)
        b = basis.shapes.reshape(NUM_SHAPES, 3 * n).astype(np.float64)
        self._b = b
        if cfg.rigid:
            b = np.concatenate([b, rigid_modes(basis.neutral).reshape(6, 3 * n)])
        bw = b * self._sqrt_vw
        gram = bw @ bw.T
        g = np.diag(gram).copy()
        act = np.flatnonzero(g > 1e-9 * max(g.max(), 1e-30))
        self._active = act[act < NUM_SHAPES]  # shapes that move something; rigid modes come after them
        self._g = g[act]
        self._scale = 1.0 / np.sqrt(self._g)  # v = w / scale
        self._bw_scaled = bw[act] * self._scale[:, None]  # (K, 3N): rows of unit energy
        a = gram[np.ix_(act, act)] * np.outer(self._scale, self._scale)
        pos = {k: i for i, k in enumerate(act)}
        for l_idx, r_idx in symmetry_pairs():
            if l_idx in pos and r_idx in pos:
                i, j = pos[l_idx], pos[r_idx]
                a[i, i] += cfg.symmetry
                a[j, j] += cfg.symmetry
                a[i, j] -= cfg.symmetry
                a[j, i] -= cfg.symmetry
        a += cfg.ridge * np.eye(len(act))
        self._eigval, self._eigvec = np.linalg.eigh(a)
        shape = act < NUM_SHAPES
        self._lower = np.where(shape, 0.0, -np.inf)
        self._upper = np.where(shape, np.sqrt(self._g), np.inf)  # bound of v (w <= 1)
        self._tol = cfg.tolerance * np.sqrt(self._g)
        cost = np.zeros(len(b))
        cost[:NUM_SHAPES] = 1.0
        for name, factor in cfg.shape_costs:
            cost[INDEX[name]] = factor
        self._linear = cfg.sparsity * cost[act] * np.sqrt(self._g)  # mu * g_k * w_k = mu * sqrt(g_k) * v_k
        self._num_shapes = int(shape.sum())
        self._rigid_b = b[act[~shape]]  # (R, 3N) unweighted rigid modes

    @property
    def conditioning(self) -> float:
        """Condition number of the scaled Gram matrix (with the priors): large means shapes the mesh
        can hardly tell apart."""
        return float(self._eigval.max() / max(self._eigval.min(), 1e-30))

    def solve(self, displacements: np.ndarray) -> SolveResult:
        """Weights for ``(T, N, 3)`` displacements (mm) from the basis' neutral mesh."""
        start = time.perf_counter()
        d = np.asarray(displacements)
        n = self.basis.num_vertices
        if d.ndim != 3 or d.shape[1:] != (n, 3) or d.shape[0] == 0:
            raise UserError(f"displacements must be (T, {n}, 3) with T > 0, got shape {d.shape}")
        if not np.isfinite(d).all():
            raise UserError("displacements contain NaN or infinite values")
        cfg = self.config
        t = d.shape[0]
        flat = d.reshape(t, 3 * n).astype(np.float64)
        c = (flat * self._sqrt_vw) @ self._bw_scaled.T - self._linear  # (T, K)
        q, lam = self._eigvec, self._eigval
        mu_t = 2.0 - 2.0 * np.cos(np.pi * np.arange(t) / t)  # eigenvalues of the path Laplacian
        # the loop runs in float32 (weights need ~1e-3; the set-up above is float64)
        inv_denom = (1.0 / (lam[None, :] + cfg.temporal * mu_t[:, None] + cfg.rho)).astype(np.float32)  # (T, K)
        c = c.astype(np.float32)
        q = q.astype(np.float32)
        qt = np.ascontiguousarray(q.T)
        z = np.zeros_like(c)
        u = np.zeros_like(c)
        lower, upper = self._lower[None, :].astype(np.float32), self._upper[None, :].astype(np.float32)
        tol = self._tol[None, :].astype(np.float32)
        alpha = cfg.relaxation
        converged = False
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            rhs = c + cfg.rho * (z - u)
            spec = scipy.fft.dct(rhs @ q, type=2, norm="ortho", axis=0, overwrite_x=True)
            spec *= inv_denom
            v = scipy.fft.idct(spec, type=2, norm="ortho", axis=0, overwrite_x=True) @ qt
            v_hat = alpha * v + (1.0 - alpha) * z
            z_old = z
            z = np.clip(v_hat + u, lower, upper)
            u = u + v_hat - z
            if it % cfg.check_every == 0 or it == cfg.max_iterations:
                if (np.abs(v - z) <= tol).all() and (np.abs(z - z_old) <= tol).all():
                    converged = True
                    break
        w_all = z.astype(np.float64) * self._scale[None, :]
        k = self._num_shapes
        weights = np.zeros((t, NUM_SHAPES))
        weights[:, self._active] = w_all[:, :k]
        weights = np.clip(weights, 0.0, 1.0)
        recon = weights @ self._b
        if w_all.shape[1] > k:
            rigid = np.linalg.norm((w_all[:, k:] @ self._rigid_b).reshape(t, n, 3), axis=-1).mean(axis=1)
        else:
            rigid = np.zeros(t)
        err = np.linalg.norm((flat - recon).reshape(t, n, 3), axis=-1)  # (T, N)
        res_face = err[:, self._face].mean(axis=1)
        res_lips = err[:, self._lips].mean(axis=1) if self._lips.size else res_face
        if not converged:
            log.warning("ARKit solve stopped after %d iterations without meeting tolerance %g", it, cfg.tolerance)
        seconds = time.perf_counter() - start
        log.debug("ARKit solve: %d frames, %d iterations, %.1f ms, residual face %.3f mm", t, it, seconds * 1e3,
                  res_face.mean())
        return SolveResult(weights=weights.astype(np.float32), residual_face_mm=res_face.astype(np.float32),
                           residual_lips_mm=res_lips.astype(np.float32), rigid_mm=rigid.astype(np.float32),
                           iterations=it, converged=converged,
                           seconds=seconds)

    def describe(self) -> dict:
        """The solver's configuration and conditioning, JSON-ready."""
        return {**asdict(self.config), "conditioning": round(self.conditioning, 1),
                "active_shapes": int(len(self._active))}
