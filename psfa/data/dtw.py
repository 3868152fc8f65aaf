"""Dynamic time warping between two feature sequences, and the time map it implies.

The cost is the Euclidean distance between frames normalised per utterance (mean and variance per
dimension), so loudness and voice colour matter less than the spectral changes. The cumulative cost
uses the symmetric (1, 1, 1) step pattern, computed one row at a time in closed form:
``D[i, j] = C[j] + min_{k <= j}(A[k] - C[k] + c[i, k])`` with ``A[k] = min(D[i-1, k-1], D[i-1, k])`` and
``C`` the running sum of the row's costs, so the inner loop is vectorised.
"""

from __future__ import annotations

import numpy as np


def normalise_frames(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    return (x - x.mean(0)) / (x.std(0) + 1e-6)


def dtw_path(a: np.ndarray, b: np.ndarray, band: float | None = None) -> np.ndarray:
    """Optimal monotone alignment of ``a (n, D)`` and ``b (m, D)``.

    Args:
        band: optional Sakoe-Chiba half width as a fraction of the longer length (``None``: no band).
    Returns:
        ``(K, 2)`` int64 index pairs from ``(0, 0)`` to ``(n - 1, m - 1)``.
    """
    a, b = normalise_frames(a), normalise_frames(b)
    n, m = len(a), len(b)
    cost = np.sqrt(np.maximum((a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2.0 * a @ b.T, 0.0))
    if band is not None:
        diagonal = np.arange(n)[:, None] * (m - 1) / max(n - 1, 1)
        cost = np.where(np.abs(np.arange(m)[None] - diagonal) > band * max(n, m), np.inf, cost)
    acc = np.empty((n, m))
    acc[0] = np.cumsum(cost[0])
    for i in range(1, n):
        prev = acc[i - 1]
        above = np.concatenate([[prev[0]], np.minimum(prev[1:], prev[:-1])])  # min(D[i-1,k], D[i-1,k-1])
        row = cost[i]
        run = np.cumsum(row)
        acc[i] = run + np.minimum.accumulate(above + row - run)
    # backtrack
    i, j = n - 1, m - 1
    path = [(i, j)]
    while i > 0 or j > 0:
        if i == 0:
            j -= 1
        elif j == 0:
            i -= 1
        else:
            k = int(np.argmin((acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])))
            if k == 0:
                i, j = i - 1, j - 1
            elif k == 1:
                i -= 1
            else:
                j -= 1
        path.append((i, j))
    return np.asarray(path[::-1], dtype=np.int64)


def time_map(path: np.ndarray, n: int) -> np.ndarray:
    """``(n,)`` float: for each frame of ``a`` the mean matched frame of ``b`` (monotone)."""
    sums = np.bincount(path[:, 0], weights=path[:, 1].astype(np.float64), minlength=n)
    counts = np.bincount(path[:, 0], minlength=n)
    return sums / np.maximum(counts, 1)


def video_time_map(features_a: np.ndarray, features_b: np.ndarray, frames_a: int, frames_b: int,
                   feature_fps: float = 50.0, video_fps: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """DTW on features, expressed on video frames.

    Returns:
        ``a_to_b (frames_a,)`` and ``b_to_a (frames_b,)``: fractional frame positions in the other clip
        for every frame of this clip (video frame k lies at ``k / video_fps`` s; feature frame f is centred
        at ``(f + 0.5) / feature_fps`` s).
    """
    path = dtw_path(features_a, features_b)

    def convert(p: np.ndarray, n_feat: int, frames: int, frames_other: int) -> np.ndarray:
        m = time_map(p, n_feat)                                     # feature frame -> other feature frame
        centres = (np.arange(n_feat) + 0.5) / feature_fps
        t = np.arange(frames) / video_fps
        other_t = np.interp(t, centres, (m + 0.5) / feature_fps)
        return np.clip(other_t * video_fps, 0.0, frames_other - 1.0)

    a_to_b = convert(path, len(features_a), frames_a, frames_b)
    b_to_a = convert(path[:, ::-1], len(features_b), frames_b, frames_a)
    return a_to_b, b_to_a


def warp(motion: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Sample ``motion (T, ...)`` at fractional frame ``positions (K,)`` by linear interpolation."""
    pos = np.clip(np.asarray(positions, dtype=np.float64), 0.0, motion.shape[0] - 1.0)
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, motion.shape[0] - 1)
    w = (pos - lo).reshape((-1,) + (1,) * (motion.ndim - 1))
    return (motion[lo] * (1.0 - w) + motion[hi] * w).astype(motion.dtype)
