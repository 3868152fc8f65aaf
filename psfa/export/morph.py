"""A morph-target basis of a displacement sequence (uncentred PCA), and its truncation error.

Uncentred so that all-zero weights give the identity mesh exactly: ``D ~= W @ B`` with ``B`` the
top right-singular vectors of ``D``. Each target is scaled so its weight track spans [-1, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MorphBasis:
    """Attributes:
        targets: ``(K, N, 3)`` float32 displacement of each target at weight 1 (input units).
        weights: ``(T, K)`` float32 per-frame weights.
        error_mean: mean per-vertex L2 error of the reconstruction (input units, mm here).
        error_max: largest per-vertex L2 error over the sequence.
        explained: fraction of the sequence's squared norm the K targets capture.
    """

    targets: np.ndarray
    weights: np.ndarray
    error_mean: float
    error_max: float
    explained: float

    @property
    def num_targets(self) -> int:
        return int(self.targets.shape[0])

    def reconstruct(self, weights: np.ndarray | None = None) -> np.ndarray:
        """``(T, K)`` weights (default: the fitted ones) -> ``(T, N, 3)`` displacements."""
        w = self.weights if weights is None else np.asarray(weights)
        return np.einsum("tk,knc->tnc", w, self.targets)


def morph_basis(displacements: np.ndarray, num_targets: int = 50) -> MorphBasis:
    """Fit ``num_targets`` morph targets (fewer when the sequence has lower rank) to ``(T, N, 3)``."""
    t, n, _ = displacements.shape
    d = displacements.reshape(t, 3 * n).astype(np.float64)
    _, s, vt = np.linalg.svd(d, full_matrices=False)
    rank = int((s > s[0] * 1e-7).sum()) if s.size and s[0] > 0 else 0
    k = max(1, min(int(num_targets), rank if rank else 1))
    basis = vt[:k]  # (K, 3N), orthonormal rows
    w = d @ basis.T  # (T, K)
    scale = np.abs(w).max(axis=0)
    scale[scale == 0] = 1.0
    targets = (basis * scale[:, None]).astype(np.float32).reshape(k, n, 3)
    weights = (w / scale).astype(np.float32)
    err = np.linalg.norm((d - (weights.astype(np.float64) @ targets.reshape(k, 3 * n))).reshape(t, n, 3), axis=-1)
    total = float((d**2).sum())
    explained = 1.0 if total == 0 else float((s[:k] ** 2).sum() / total)
    return MorphBasis(targets, weights, float(err.mean()), float(err.max()), explained)


def project_onto(displacements: np.ndarray, targets: np.ndarray) -> MorphBasis:
    """Least-squares weights of ``(T, N, 3)`` displacements on given ``(K, N, 3)`` targets (e.g. the
    decoder's 50-d expression basis), with the resulting truncation error."""
    t, n, _ = displacements.shape
    if targets.ndim != 3 or targets.shape[1:] != (n, 3):
        raise ValueError(f"targets must be (K, {n}, 3), got {targets.shape}")
    k = targets.shape[0]
    d = displacements.reshape(t, 3 * n).astype(np.float64)
    b = targets.reshape(k, 3 * n).astype(np.float64)
    w, *_ = np.linalg.lstsq(b.T, d.T, rcond=None)  # (K, T)
    w = w.T
    err = np.linalg.norm((d - w @ b).reshape(t, n, 3), axis=-1)
    total = float((d**2).sum())
    explained = 1.0 if total == 0 else 1.0 - float(((d - w @ b) ** 2).sum()) / total
    return MorphBasis(targets.astype(np.float32), w.astype(np.float32), float(err.mean()), float(err.max()), explained)
