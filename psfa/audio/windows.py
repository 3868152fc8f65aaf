"""The paper's audio windows: W feature frames centred on each video frame time.

With the frame convention of :mod:`psfa.audio.features` (frame k centred at ``(k + 0.5) / feature_fps``),
the window of video frame t holds the features at times ``t / video_fps + (w - (W - 1) / 2) / feature_fps``
for ``w = 0 .. W - 1``: W / 2 frames before and W / 2 after the video time (160 ms each side at W = 16).
Values between frames are linearly interpolated (exact frames at 25 fps video and 50 fps features);
positions outside the audio read the features of silence.
"""

from __future__ import annotations

import numpy as np


def window_positions(num_frames: int, video_fps: float = 25.0, feature_fps: float = 50.0, width: int = 16,
                     first_frame: int = 0) -> np.ndarray:
    """``(T, W)`` fractional feature-frame indices of the windows of video frames ``first_frame ..``."""
    t = (np.arange(num_frames, dtype=np.float64) + first_frame) / video_fps
    offsets = (np.arange(width, dtype=np.float64) - (width - 1) / 2.0) / feature_fps
    return (t[:, None] + offsets[None]) * feature_fps - 0.5


def audio_windows(features: np.ndarray, num_frames: int, silence: np.ndarray, video_fps: float = 25.0,
                  feature_fps: float = 50.0, width: int = 16, first_frame: int = 0) -> np.ndarray:
    """Feature windows for ``num_frames`` video frames.

    Args:
        features: ``(F, D)`` frames at ``feature_fps``.
        num_frames: T, the number of video frames wanted.
        silence: ``(D,)`` features of silence, used outside ``[0, F)``.
        first_frame: index of the first video frame (to cut windows for a sub-sequence only).
    Returns:
        ``(T, width, D)`` float32.
    """
    features = np.asarray(features, dtype=np.float32)
    silence = np.asarray(silence, dtype=np.float32).reshape(1, -1)
    if features.ndim != 2 or features.shape[1] != silence.shape[1]:
        raise ValueError(f"features {features.shape} and silence {silence.shape} disagree")
    pos = window_positions(num_frames, video_fps, feature_fps, width, first_frame)
    pad = width + 2
    padded = np.concatenate([np.repeat(silence, pad, 0), features, np.repeat(silence, pad, 0)], axis=0)
    p = np.clip(pos + pad, 0.0, padded.shape[0] - 1.0)
    lo = np.floor(p).astype(np.int64)
    hi = np.minimum(lo + 1, padded.shape[0] - 1)
    w = (p - lo)[..., None].astype(np.float32)
    out = padded[lo] * (1.0 - w) + padded[hi] * w
    return out.astype(np.float32)
