"""Small media files generated with PyAV for the upload tests (no real clips needed)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import numpy as np


def make_video(path: Path, seconds: float, audio: bool = True, size: int = 64, fps: int = 25) -> Path:
    """An MP4 (mpeg4 video, AAC audio when ``audio``) of moving noise and a tone."""
    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as c:
        v = c.add_stream("mpeg4", rate=fps)
        v.width = v.height = size
        v.pix_fmt = "yuv420p"
        a = None
        if audio:
            a = c.add_stream("aac", rate=16000)
            a.layout = "mono"
        for _ in range(int(seconds * fps)):
            img = rng.integers(0, 255, (size, size, 3), dtype=np.uint8)
            frame = av.VideoFrame.from_ndarray(img, format="rgb24")
            for p in v.encode(frame):
                c.mux(p)
        for p in v.encode():
            c.mux(p)
        if a is not None:
            n = int(seconds * 16000)
            t = np.arange(n) / 16000
            tone = (0.2 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
            for start in range(0, n, 1024):
                chunk = tone[start:start + 1024]
                frame = av.AudioFrame.from_ndarray(chunk[None, :], format="flt", layout="mono")
                frame.sample_rate = 16000
                frame.pts = start
                frame.time_base = Fraction(1, 16000)
                for p in a.encode(frame):
                    c.mux(p)
            for p in a.encode():
                c.mux(p)
    return path


def make_wav(path: Path, seconds: float) -> Path:
    import wave

    n = int(seconds * 16000)
    data = (0.2 * np.sin(2 * np.pi * 220 * np.arange(n) / 16000) * 32767).astype("<i2")
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes(data.tobytes())
    return path
