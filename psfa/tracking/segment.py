"""Split a recording at speech pauses into sentence-like pieces of a few seconds.

Pauses are runs of frames whose audio energy is low relative to the recording's own level range
(adaptive, so it works for quiet and loud recordings alike). Pauses of at least
``sentence_pause_s`` always end a piece; shorter ones are used only to keep pieces under
``max_seconds``. Frames whose tracking confidence is about zero (long untracked gaps) are cut out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SegmentConfig:
    """Pause detection and piece length limits (seconds)."""

    max_seconds: float = 10.0
    min_seconds: float = 1.2  # a training window is 20 + 8 frames = 1.12 s
    min_pause_s: float = 0.2
    sentence_pause_s: float = 0.45
    margin_s: float = 0.16
    silence_fraction: float = 0.3
    min_confidence: float = 0.05


def frame_energy_db(audio: np.ndarray, num_frames: int, fps: float = 25.0, sample_rate: int = 16000) -> np.ndarray:
    """``(S,)`` audio -> ``(num_frames,)`` RMS level in dB of each video frame's audio span."""
    hop = sample_rate / fps
    out = np.full(num_frames, -120.0)
    for k in range(num_frames):
        seg = audio[int(round(k * hop)) : int(round((k + 1) * hop))]
        if seg.size:
            out[k] = 10.0 * np.log10(float(np.mean(seg.astype(np.float64) ** 2)) + 1e-12)
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[start, end)`` of True."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def split_pieces(audio: np.ndarray, confidence: np.ndarray, fps: float = 25.0, sample_rate: int = 16000,
                 config: SegmentConfig = SegmentConfig()) -> list[tuple[int, int]]:
    """Frame ranges ``[start, end)`` of sentence-like pieces.

    Args:
        audio: ``(S,)`` mono on the motion's clock; confidence: ``(T,)`` per-frame tracking confidence.
    """
    t = len(confidence)
    db = frame_energy_db(audio, t, fps, sample_rate)
    lo, hi = np.percentile(db, 10), np.percentile(db, 95)
    silent = db < lo + config.silence_fraction * (hi - lo)
    min_pause = max(1, int(round(config.min_pause_s * fps)))
    pauses = [(a, b) for a, b in _runs(silent) if b - a >= min_pause]
    margin = int(round(config.margin_s * fps))
    max_len = int(round(config.max_seconds * fps))

    def cut(a: int, b: int, p: tuple[int, int]) -> list[tuple[int, int]]:
        ps, pe = max(p[0], a), min(p[1], b)
        half = (ps + pe) // 2
        return [(a, min(ps + margin, half)), (max(pe - margin, half), b)]

    def split(a: int, b: int) -> list[tuple[int, int]]:
        inner = [p for p in pauses if p[0] > a and p[1] < b]
        long = [p for p in inner if p[1] - p[0] >= config.sentence_pause_s * fps]
        if long:
            p = max(long, key=lambda q: q[1] - q[0])
        elif b - a > max_len:
            if inner:
                p = max(inner, key=lambda q: q[1] - q[0])
            else:  # no pause at all: cut at the quietest frame of the middle half
                q = a + (b - a) // 4 + int(np.argmin(db[a + (b - a) // 4 : b - (b - a) // 4]))
                p = (q, q + 1)
        else:
            return [(a, b)]
        left, right = cut(a, b, p)
        return split(*left) + split(*right)

    good = confidence >= config.min_confidence
    pieces: list[tuple[int, int]] = []
    for a, b in _runs(good):
        pieces.extend(split(a, b))
    min_len = config.min_seconds * fps
    out = []
    for a, b in pieces:
        # trim leading/trailing silence beyond the margin
        speech = np.flatnonzero(~silent[a:b])
        if speech.size == 0:
            continue
        a2 = max(a, a + int(speech[0]) - margin)
        b2 = min(b, a + int(speech[-1]) + 1 + margin)
        if b2 - a2 >= min_len:
            out.append((a2, b2))
    return out
