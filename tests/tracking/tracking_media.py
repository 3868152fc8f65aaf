"""Helpers for tracking tests: write small videos with PyAV."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np


def write_video(path: Path, frames, fps: float = 25.0, audio: np.ndarray | None = None, sample_rate: int = 16000,
                crf: int = 12, times: np.ndarray | None = None, audio_start_s: float = 0.0,
                display_rotation: int = 0) -> Path:
    """Encode ``frames`` (iterable of ``(H, W, 3)`` uint8 RGB) to H.264, with mono AAC ``audio`` if given.

    ``times`` (s) gives each frame its own timestamp (variable frame rate); ``audio_start_s`` starts
    the audio stream later than the video; ``display_rotation`` (degrees counter-clockwise) sets the
    display matrix, as phones do for videos stored sideways.
    """
    import av

    frames = list(frames)
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
        vs.width, vs.height, vs.pix_fmt = w, h, "yuv420p"
        vs.options = {"crf": str(crf), "preset": "veryfast"}
        if display_rotation:
            vs.set_display_rotation(display_rotation)
        if times is not None:
            vs.codec_context.time_base = Fraction(1, 1000)
        as_ = None
        if audio is not None:
            as_ = out.add_stream("aac", rate=sample_rate)
            as_.layout = "mono"
        for k, im in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format="rgb24")
            if times is not None:
                vf.pts = int(round(times[k] * 1000))
                vf.time_base = Fraction(1, 1000)
            for pkt in vs.encode(vf):
                out.mux(pkt)
        for pkt in vs.encode(None):
            out.mux(pkt)
        if as_ is not None:
            pcm = (np.clip(audio, -1, 1) * 32767).astype(np.int16)
            step = 1024
            for k in range(0, len(pcm), step):
                chunk = pcm[k : k + step]
                fr = av.AudioFrame.from_ndarray(chunk[None, :], format="s16", layout="mono")
                fr.sample_rate = sample_rate
                fr.pts = k + int(round(audio_start_s * sample_rate))
                for pkt in as_.encode(fr):
                    out.mux(pkt)
            for pkt in as_.encode(None):
                out.mux(pkt)
    return path


def speechlike_audio(seconds: float, sample_rate: int = 16000, seed: int = 0) -> np.ndarray:
    """Noise bursts (syllables) separated by pauses, for files that need an audio track."""
    rng = np.random.default_rng(seed)
    n = int(seconds * sample_rate)
    t = np.arange(n) / sample_rate
    env = (np.sin(2 * np.pi * 4.0 * t) > 0.2).astype(np.float32)
    return (0.2 * env * rng.standard_normal(n)).astype(np.float32)
