"""Synthetic motion on a real topology, for tests, benchmarks and demos (not a model output).

``jaw_motion`` opens and closes the jaw like syllables: the lower face rotates about a pivot behind
the mouth (roughly where the jaw hinges), weighted by how far below the upper lip a vertex lies.
"""

from __future__ import annotations

import numpy as np

from psfa.topology import Topology


def jaw_weights(topology: Topology) -> np.ndarray:
    """``(N,)`` in [0, 1]: 1 below the upper inner lip, fading to 0 from the mouth corners to the cheeks."""
    t = topology.template.astype(np.float64)
    mark = topology.landmarks
    # the upper inner lip as a curve y(x) through the mouth corners; what lies below it is the jaw
    upper = np.concatenate([topology.lip_pairs[:, 0], [mark["mouth_left"], mark["mouth_right"]]])
    order = np.argsort(t[upper, 0])
    curve = np.interp(t[:, 0], t[upper[order], 0], t[upper[order], 1])
    wy = (t[:, 1] < curve - 1e-3).astype(np.float64)
    x_corner = 0.5 * abs(t[mark["mouth_left"], 0] - t[mark["mouth_right"], 0])
    x_side = 0.5 * abs(t[mark["left_cheek"], 0] - t[mark["right_cheek"], 0])
    wx = np.clip((x_side - np.abs(t[:, 0])) / max(x_side - x_corner, 1e-6), 0.0, 1.0)
    return wy * wx


def jaw_open(topology: Topology, opening: np.ndarray) -> np.ndarray:
    """Displacements for given jaw openings.

    Args:
        opening: ``(T,)`` lip-gap increase in mm at the mouth centre (0 = the template).
    Returns:
        ``(T, N, 3)`` float32 displacements in mm.
    """
    t = topology.template.astype(np.float64)
    w = jaw_weights(topology)
    mark = topology.landmarks
    lower = t[mark["lower_lip_inner"]]
    pivot = np.array([0.0, lower[1] + 15.0, lower[2] - 80.0])
    radius = float(np.hypot(*(lower[1:] - pivot[1:])))
    # negative angle about +x: the chin moves down and back (arc length at the lower lip = opening)
    angles = -np.asarray(opening, dtype=np.float64) / radius
    rel = t - pivot
    out = np.empty((len(angles), len(t), 3), dtype=np.float32)
    for k, a in enumerate(angles):
        theta = a * w  # (N,) per-vertex rotation about the x axis
        c, s = np.cos(theta), np.sin(theta)
        y = rel[:, 1] * c + rel[:, 2] * s
        z = -rel[:, 1] * s + rel[:, 2] * c
        out[k, :, 0] = 0.0
        out[k, :, 1] = y - rel[:, 1]
        out[k, :, 2] = z - rel[:, 2]
    return out


def syllable_openings(num_frames: int, fps: float = 25.0, rate_hz: float = 4.0, max_mm: float = 12.0,
                      seed: int = 0) -> np.ndarray:
    """``(T,)`` jaw openings in mm: raised-cosine syllables at about ``rate_hz`` with varied heights."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / fps
    phase = 2 * np.pi * rate_hz * t
    heights = rng.uniform(0.4, 1.0, size=int(np.ceil(rate_hz * t[-1])) + 2 if num_frames else 1)
    idx = np.floor(rate_hz * t).astype(int)
    return (0.5 * (1 - np.cos(phase)) * heights[idx] * max_mm).astype(np.float32)


def tone(seconds: float, sample_rate: int = 16000, freq: float = 220.0, start: float = 0.0) -> np.ndarray:
    """``(S,)`` float32 sine of amplitude 0.3, silent before ``start`` seconds."""
    n = int(round(seconds * sample_rate))
    t = np.arange(n) / sample_rate
    out = 0.3 * np.sin(2 * np.pi * freq * t)
    out[t < start] = 0.0
    return out.astype(np.float32)
