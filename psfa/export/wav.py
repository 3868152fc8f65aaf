"""16-bit PCM WAV writing (stdlib ``wave``): the audio beside a GLB, and ffmpeg's audio input."""

from __future__ import annotations

import wave
from pathlib import Path

import numpy as np


def write_wav(path: Path | str, audio: np.ndarray, sample_rate: int) -> Path:
    """Write ``(S,)`` float audio in [-1, 1] as 16-bit mono PCM. Returns the path."""
    pcm = (np.clip(np.asarray(audio, np.float64), -1.0, 1.0) * 32767.0).round().astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(int(sample_rate))
        w.writeframes(pcm.tobytes())
    return Path(path)
