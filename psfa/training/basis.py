"""The decoder's last-layer initialisation: a PCA basis of training displacements (FLAME's place)."""

from __future__ import annotations

import numpy as np

from psfa.data.corpus import Corpus


def collect_frames(corpora: list[Corpus], max_frames: int, seed: int = 0, subjects: list[str] | None = None
                   ) -> np.ndarray:
    """Up to ``max_frames`` displacement frames ``(F, N, 3)`` drawn evenly from the corpora's clips."""
    frames = []
    for corpus in corpora:
        for info in corpus.infos:
            if subjects is not None and info.subject not in subjects:
                continue
            frames.append(corpus.load(info.id).displacements)
    if not frames:
        raise ValueError("no training clips to build the displacement basis from")
    allf = np.concatenate(frames, axis=0)
    if len(allf) > max_frames:
        idx = np.sort(np.random.default_rng(seed).choice(len(allf), max_frames, replace=False))
        allf = allf[idx]
    return allf.astype(np.float32)


def pca_basis(frames: np.ndarray, size: int, seed: int = 0) -> tuple[np.ndarray, float]:
    """Uncentred PCA of ``frames (F, N, 3)``.

    Returns ``components (size, N, 3)`` scaled by each component's RMS coefficient (so unit
    coefficients are typical motions, like FLAME's expression basis) and the displacement RMS (mm)
    used to normalise the encoders' inputs. Missing components (fewer frames than ``size``) are small
    random directions.
    """
    f, n, _ = frames.shape
    x = frames.reshape(f, -1).astype(np.float64)
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    k = min(size, len(s))
    comps = vt[:k] * (s[:k, None] / np.sqrt(max(f, 1)))
    if k < size:
        rng = np.random.default_rng(seed)
        extra = rng.standard_normal((size - k, x.shape[1])) * (1e-3 * (s[0] / np.sqrt(f) if len(s) else 1.0)) / np.sqrt(x.shape[1])
        comps = np.concatenate([comps, extra])
    rms = float(np.sqrt((x ** 2).mean())) if x.size else 1.0
    return comps.reshape(size, n, 3).astype(np.float32), max(rms, 1e-3)
