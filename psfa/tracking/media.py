"""Streaming media access with PyAV: probe, decode 16 kHz mono audio, iterate timed RGB frames.

Times are seconds on one clock whose origin is the first video frame, so audio sample ``s`` of
:func:`decode_audio` lies at ``s / sample_rate`` seconds on the same clock as the frame times of
:func:`iter_frames` (the container's audio/video start offset is removed here). Variable frame rate
is fine: every frame carries its own presentation time.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from psfa.audio.decode import load_audio
from psfa.errors import InputMediaError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MediaInfo:
    """What the container says about a video (before decoding)."""

    path: str
    duration_s: float
    width: int
    height: int
    fps: float
    video_codec: str
    has_audio: bool
    audio_codec: str | None
    audio_rate: int | None
    video_start_s: float
    audio_start_s: float | None


def _open(path: Path):
    import av

    if not Path(path).is_file():
        raise InputMediaError(f"{path}: no such file", code="not-a-video")
    try:
        return av.open(str(path))
    except Exception as exc:  # PyAV raises many FFmpegError subclasses; any of them means unreadable
        raise InputMediaError(f"{Path(path).name} is not a readable video ({type(exc).__name__}: {exc})",
                              code="not-a-video") from exc


def _seconds(value: int | None, time_base: Fraction | None) -> float | None:
    if value is None or time_base is None:
        return None
    return float(value * time_base)


def probe(path: Path) -> MediaInfo:
    """Read the container header. Raises InputMediaError "not-a-video" / "no-audio"."""
    with _open(path) as container:
        if not container.streams.video:
            raise InputMediaError(f"{Path(path).name} has no video stream (an audio-only file?)", code="not-a-video")
        v = container.streams.video[0]
        if not v.width or not v.height:
            raise InputMediaError(f"{Path(path).name}: the video stream has no picture size", code="not-a-video")
        a = container.streams.audio[0] if container.streams.audio else None
        duration = _seconds(v.duration, v.time_base)
        if duration is None and container.duration is not None:
            duration = container.duration / 1e6
        rate = v.average_rate or v.guessed_rate or v.base_rate
        fps = float(rate) if rate else 0.0
        if duration is None and v.frames and fps:
            duration = v.frames / fps
        return MediaInfo(
            path=str(path), duration_s=float(duration or 0.0), width=int(v.width), height=int(v.height),
            fps=fps, video_codec=v.codec_context.name, has_audio=a is not None,
            audio_codec=a.codec_context.name if a is not None else None,
            audio_rate=int(a.rate) if a is not None and a.rate else None,
            video_start_s=_seconds(v.start_time, v.time_base) or 0.0,
            audio_start_s=_seconds(a.start_time, a.time_base) if a is not None else None,
        )


def decode_audio(path: Path, sample_rate: int = 16000, video_start_s: float = 0.0, audio_start_s: float | None = None,
                 offset_s: float = 0.0, duration_s: float | None = None) -> np.ndarray:
    """Decode the first audio stream to ``(S,)`` float32 mono at ``sample_rate``, on the video clock.

    Decoding is :func:`psfa.audio.decode.load_audio` (the same decoder, downmix and clipping as every
    other audio path in PSFA, so training and inference features match). Audio that starts before the
    first video frame is trimmed, audio that starts later is padded with silence (``audio_start_s`` /
    ``video_start_s``: the streams' start times); ``offset_s`` delays the audio further (negative:
    earlier). With ``duration_s`` the result is cut or zero-padded to ``round(duration_s * sample_rate)``.
    """
    try:
        audio = load_audio(path, sample_rate=sample_rate)
    except InputMediaError as exc:
        raise InputMediaError(f"{Path(path).name}: no usable audio track ({exc}); enrollment needs the voice",
                              code="no-audio") from exc
    if not np.any(audio):
        raise InputMediaError(f"{Path(path).name}: the audio track is silent", code="no-audio")
    lead = (audio_start_s if audio_start_s is not None else video_start_s) - video_start_s + offset_s
    shift = int(round(lead * sample_rate))
    if shift > 0:
        audio = np.concatenate([np.zeros(shift, np.float32), audio])
    elif shift < 0:
        audio = audio[-shift:]
    if duration_s is not None:
        n = int(round(duration_s * sample_rate))
        audio = audio[:n] if audio.size >= n else np.pad(audio, (0, n - audio.size))
    return np.ascontiguousarray(audio, dtype=np.float32)


@dataclass(frozen=True)
class TimedFrame:
    """One decoded picture: ``image (H, W, 3)`` uint8 RGB and its time ``t`` (s, video clock)."""

    index: int
    t: float
    image: np.ndarray


def iter_frames(path: Path, max_long_side: int = 0, end_s: float | None = None) -> Iterator[TimedFrame]:
    """Yield the video's frames in order, one at a time (bounded memory).

    ``max_long_side`` > 0 downscales frames whose long side is larger (aspect ratio kept); frames at
    or after ``end_s`` seconds are not decoded. Frames with a display rotation (phone videos stored
    sideways) are turned upright, as a player would show them.
    """
    import av

    with _open(path) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        start = _seconds(stream.start_time, stream.time_base)
        w, h = stream.width, stream.height
        scale = 1.0
        if max_long_side and max(w, h) > max_long_side:
            scale = max_long_side / max(w, h)
        size = (max(2, int(round(w * scale / 2)) * 2), max(2, int(round(h * scale / 2)) * 2))
        index = 0
        last_t = -np.inf
        try:
            for frame in container.decode(stream):
                t = frame.time
                if t is None:
                    t = last_t + (1.0 / 25.0) if np.isfinite(last_t) else 0.0
                if start is None:
                    start = float(t)
                t = float(t) - start
                if t <= last_t:  # duplicated or out-of-order timestamps: keep the clock monotonic
                    t = last_t + 1e-3
                if end_s is not None and t >= end_s - 1e-6:
                    break
                last_t = t
                if scale != 1.0:
                    image = frame.to_ndarray(format="rgb24", width=size[0], height=size[1])
                else:
                    image = frame.to_ndarray(format="rgb24")
                quarter = int(round(float(getattr(frame, "rotation", 0) or 0) / 90.0)) % 4
                if quarter:  # phone videos: stored sideways with a display matrix; show them upright
                    image = np.ascontiguousarray(np.rot90(image, k=-quarter))
                yield TimedFrame(index=index, t=t, image=image)
                index += 1
        except av.FFmpegError as exc:
            if index == 0:
                raise InputMediaError(f"{Path(path).name}: no picture can be decoded ({exc})", code="not-a-video") from exc
            log.warning("%s: video decoding stopped after %d frames: %s", path, index, exc)
