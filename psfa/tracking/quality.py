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
