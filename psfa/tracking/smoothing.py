"""Temporal smoothing of per-frame displacements that keeps lip closures.

Savitzky-Golay filters (local polynomial fits, zero phase) keep the depth of short extrema much
better than moving averages or Gaussians of the same noise reduction, which matters for bilabial
closures (/p b m/ last 2-4 frames at 25 fps). The lips get a short window, the rest of the face a
longer one. The presets were chosen by measurement (``psfa.bench.tracking``, docs/benchmarks/tracking.md):
jitter of the stable vertices against the lift of lip-gap minima on real clips.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter


@dataclass(frozen=True)
class SmoothingConfig:
    """Savitzky-Golay windows (frames at 25 fps, odd; 1 = off) and polynomial order."""

    lip_window: int = 5
    face_window: int = 9
    order: int = 2


PRESETS: dict[str, SmoothingConfig] = {
    "none": SmoothingConfig(1, 1, 2),
    "default": SmoothingConfig(5, 9, 2),
    "light": SmoothingConfig(5, 5, 2),
    "lips-off": SmoothingConfig(1, 9, 2),
    "strong": SmoothingConfig(7, 13, 2),
}


def get_smoothing(name: str) -> SmoothingConfig:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"unknown smoothing {name!r}; choose from {', '.join(PRESETS)}") from None


def _savgol(x: np.ndarray, window: int, order: int) -> np.ndarray:
    if window <= 1:
        return x
    window = min(window, x.shape[0] if x.shape[0] % 2 else x.shape[0] - 1)
    if window <= order:
        return x
    return savgol_filter(x, window, order, axis=0, mode="interp")


def smooth_motion(displacements: np.ndarray, lip_vertices: np.ndarray, config: SmoothingConfig) -> np.ndarray:
    """Smooth ``(T, N, 3)`` displacements along time; ``lip_vertices`` get ``config.lip_window``."""
    x = np.asarray(displacements, np.float64)
    out = _savgol(x, config.face_window, config.order)
    if config.lip_window != config.face_window:
        out = out.copy() if out is x else out
        out[:, lip_vertices] = _savgol(x[:, lip_vertices], config.lip_window, config.order)
    return out.astype(np.float32)


def smooth_series(x: np.ndarray, window: int, order: int = 2) -> np.ndarray:
    """Smooth any ``(T, ...)`` series with one Savitzky-Golay window (e.g. flattened head poses)."""
    return _savgol(np.asarray(x, np.float64), window, order)


def jitter_mm(displacements: np.ndarray, vertices: np.ndarray) -> float:
    """White-noise level (mm) of ``vertices``: median over frames of RMS(2nd difference) / sqrt(6).

    For i.i.d. noise of std sigma per coordinate the second difference has variance 6 sigma^2, while
    smooth motion contributes little, so this estimates the per-coordinate noise of still vertices.
    """
    d = np.asarray(displacements, np.float64)[:, vertices]
    if d.shape[0] < 3:
        return 0.0
    acc = d[2:] - 2 * d[1:-1] + d[:-2]
    per_frame = np.sqrt((acc**2).mean(axis=(1, 2)))
    return float(np.median(per_frame) / np.sqrt(6.0))


def closure_lift_mm(raw_gap: np.ndarray, smooth_gap: np.ndarray, closed_mm: float | None = None) -> dict:
    """How much smoothing fills in lip closures.

    A closure event is a run of frames whose raw inner-lip gap is below ``closed_mm`` (default: the
    raw gap's 10th percentile + 1 mm). Per event the lift is ``min(smooth) - min(raw)`` over the run
    (0 = the lips still meet as deeply; positive = closures filled in). Returns the event count and
    the mean / 90th percentile lift in mm.
    """
    g = np.asarray(raw_gap, np.float64)
    s = np.asarray(smooth_gap, np.float64)
    if g.size == 0:
        return {"closures": 0, "mean_lift_mm": 0.0, "p90_lift_mm": 0.0}
    thr = closed_mm if closed_mm is not None else float(np.percentile(g, 10) + 1.0)
    m = np.concatenate([[0], (g < thr).astype(np.int8), [0]])
    d = np.diff(m)
    runs = list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))
    if not runs:
        return {"closures": 0, "mean_lift_mm": 0.0, "p90_lift_mm": 0.0}
    lift = np.array([s[a:b].min() - g[a:b].min() for a, b in runs])
    return {"closures": len(runs), "mean_lift_mm": float(lift.mean()), "p90_lift_mm": float(np.percentile(lift, 90))}
