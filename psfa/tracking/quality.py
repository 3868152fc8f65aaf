"""The quality report stored in a recording's ``meta.json`` (all plain JSON numbers)."""

from __future__ import annotations

import numpy as np


def gap_runs(tracked: np.ndarray, times: np.ndarray) -> list[tuple[float, float]]:
    """Untracked runs of source frames as ``(start_s, end_s)``."""
    m = np.concatenate([[False], ~tracked, [False]]).astype(np.int8)
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    step = float(np.median(np.diff(times))) if len(times) > 1 else 0.04
    return [(float(times[a]), float(times[b - 1] + step)) for a, b in zip(starts, ends)]


def summary(x: np.ndarray) -> dict:
    """min / 5th / median / 95th percentile / max, rounded to 0.01."""
    x = np.asarray(x, np.float64)
    q = np.percentile(x, [0, 5, 50, 95, 100]) if x.size else [0.0] * 5
    return {k: round(float(v), 2) for k, v in zip(("min", "p5", "median", "p95", "max"), q)}


def build_report(*, duration_s: float, frames: int, times: np.ndarray, tracked: np.ndarray, width: int,
                 height: int, ipd_px: np.ndarray, face_width_px: np.ndarray, second_face_fraction: float,
                 jitter_raw_mm: float, jitter_mm: float, lip_gap_mm: np.ndarray, closure: dict,
                 align_rms_mm: np.ndarray, mm_per_px: float, audio_offset_s: float, smoothing: str,
                 timings_s: dict) -> dict:
    gaps = gap_runs(tracked, times)
    intervals = np.diff(times) if len(times) > 1 else np.array([0.04])
    src_fps = 1.0 / float(np.median(intervals))
    return {
        "duration_s": round(duration_s, 3),
        "frames": int(frames),
        "source_frames": int(len(times)),
        "source_fps": round(src_fps, 3),
        "variable_frame_rate": bool(np.std(intervals) > 0.05 * np.mean(intervals)),
        "resolution": [int(width), int(height)],
        "tracked_fraction": round(float(tracked.mean()) if len(tracked) else 0.0, 4),
        "gaps": {"count": len(gaps), "longest_s": round(max((b - a for a, b in gaps), default=0.0), 3),
                 "spans_s": [[round(a, 2), round(b, 2)] for a, b in gaps[:50]]},
        "jitter_stable_mm": {"raw": round(jitter_raw_mm, 4), "smoothed": round(jitter_mm, 4)},
        "lip_gap_mm": summary(lip_gap_mm),
        "closure_lift_mm": {k: (round(v, 3) if isinstance(v, float) else v) for k, v in closure.items()},
        "face_size_px": {"interpupillary": summary(ipd_px), "width": summary(face_width_px)},
        "second_face_fraction": round(second_face_fraction, 4),
        "alignment_rms_mm": summary(align_rms_mm),
        "mm_per_px": round(mm_per_px, 5),
        "audio_offset_s": round(audio_offset_s, 4),
        "smoothing": smoothing,
        "timings_s": {k: round(v, 3) for k, v in timings_s.items()},
    }


def frame_rms(audio: np.ndarray, num_frames: int, fps: float = 25.0, sample_rate: int = 16000) -> np.ndarray:
    """``(num_frames,)`` RMS amplitude of each video frame's span of ``(S,)`` audio."""
    hop = sample_rate / fps
    out = np.zeros(num_frames)
    for k in range(num_frames):
        seg = np.asarray(audio[int(round(k * hop)) : int(round((k + 1) * hop))], np.float64)
        out[k] = np.sqrt(np.mean(seg**2)) if seg.size else 0.0
    return out


def _moving(x: np.ndarray, w: int) -> np.ndarray:
    pad = np.pad(x, (w // 2, w // 2), mode="edge")
    return np.convolve(pad, np.ones(w) / w, mode="valid")[: len(x)]


def _lagged_corr(a: np.ndarray, b: np.ndarray, lag: int) -> float:
    """Pearson correlation of ``a[t]`` with ``b[t - lag]`` (negative lag: ``a`` leads)."""
    n = min(len(a), len(b))
    a, b = a[:n], b[:n]
    x, y = (a[lag:], b[: n - lag]) if lag >= 0 else (a[: n + lag], b[-lag:])
    if x.size < 3 or np.std(x) == 0 or np.std(y) == 0:
        return 0.0
    return float(np.corrcoef(x, y)[0, 1])


def lip_speech_sync(lip_gap: np.ndarray, audio: np.ndarray, fps: float = 25.0, sample_rate: int = 16000,
                    window: int = 7, max_lag: int = 8) -> dict:
    """Do the lips move when the person speaks? Correlation of lip activity with the speech envelope.

    Lip activity is the moving standard deviation of the inner-lip gap over ``window`` frames (0.28 s:
    about a syllable), the envelope the moving mean of the per-frame audio RMS over the same window.
    Returns the best Pearson correlation over lags in ``[-max_lag, max_lag]`` frames and that lag
    (negative: the lips lead the sound, as they naturally do by ~0.1-0.2 s). Measured on real clips:
    see docs/benchmarks/tracking.md (v_tedlieu_01: 0.43 at -4 frames; circular-shift null p99 0.15).
    """
    g = np.asarray(lip_gap, np.float64)
    activity = np.sqrt(np.maximum(_moving(g**2, window) - _moving(g, window) ** 2, 0.0))
    envelope = _moving(frame_rms(audio, len(g), fps, sample_rate), window)
    corrs = {lag: _lagged_corr(activity, envelope, lag) for lag in range(-max_lag, max_lag + 1)}
    best = max(corrs, key=corrs.__getitem__)
    return {"correlation": round(corrs[best], 3), "lag_frames": int(best), "lag_s": round(best / fps, 3)}
