"""Decode any audio or video container to 16 kHz mono float32 (PyAV, in process).

``load_audio`` raises :class:`psfa.errors.InputMediaError` with a message a user can act on when a file
is missing, empty, corrupt, or has no audio stream.
"""

from __future__ import annotations

import logging
from math import gcd
from pathlib import Path

import numpy as np

from psfa.errors import InputMediaError

log = logging.getLogger(__name__)

SAMPLE_RATE = 16000


def load_audio(path: Path | str, sample_rate: int = SAMPLE_RATE, normalize: bool = False,
               max_seconds: float | None = None) -> np.ndarray:
    """Decode the first audio stream of ``path`` to mono float32 at ``sample_rate``.

    Args:
        path: any container PyAV/FFmpeg reads (wav, mp3, flac, ogg, m4a, mp4, mkv, webm, mpg ...).
        sample_rate: output rate in Hz (16 kHz everywhere in PSFA).
        normalize: apply :func:`normalise_loudness` to the result.
        max_seconds: stop decoding after this much audio (``None``: all of it).
    Returns:
        ``(S,)`` float32 in [-1, 1].
    Raises:
        InputMediaError: the file is missing, empty, unreadable or has no audio stream.
    """
    path = Path(path)
    if not path.is_file():
        raise InputMediaError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise InputMediaError(f"{path}: the file is empty")
    audio = _pcm16_wav(path, sample_rate, max_seconds)
    if audio is None:
        audio = _decode_with_av(path, sample_rate, max_seconds)
    if audio.size == 0:
        raise InputMediaError(f"{path}: the audio stream holds no samples")
    if not np.isfinite(audio).all():
        raise InputMediaError(f"{path}: the audio holds invalid (NaN or infinite) samples")
    audio = np.clip(audio, -1.0, 1.0)
    return normalise_loudness(audio) if normalize else audio


def _pcm16_wav(path: Path, sample_rate: int, max_seconds: float | None) -> np.ndarray | None:
    """A 16-bit PCM WAV file already at ``sample_rate`` read directly: ``(S,)`` float32, the same
    numbers FFmpeg's decoder gives (``x / 32768``, channels averaged), about 10x faster than the
    frame-by-frame decode on a short request. None for any other file (PyAV decodes it)."""
    import wave

    try:  # wave.open refuses anything but a RIFF/WAVE file (wave.Error)
        with wave.open(str(path), "rb") as w:
            if w.getsampwidth() != 2 or w.getframerate() != sample_rate or w.getcomptype() != "NONE":
                return None
            channels = w.getnchannels()
            n = w.getnframes() if max_seconds is None else min(w.getnframes(), int(max_seconds * sample_rate))
            data = w.readframes(n)
    except (wave.Error, EOFError, OSError):
        return None  # extensible headers, odd chunks, truncation: PyAV decides
    pcm = np.frombuffer(data[: len(data) // (2 * channels) * 2 * channels], "<i2").reshape(-1, channels)
    planar = pcm.T.astype(np.float32) * np.float32(1.0 / 32768.0)
    return planar.mean(axis=0).astype(np.float32)


def _decode_with_av(path: Path, sample_rate: int, max_seconds: float | None) -> np.ndarray:
    """Any container through PyAV: ``(S,)`` float32 at ``sample_rate``, channels averaged."""
    import av

    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, UnicodeDecodeError, ValueError) as exc:
        raise InputMediaError(f"{path}: not a readable audio or video file ({exc.__class__.__name__}: {exc})") from exc
    chunks: list[np.ndarray] = []
    total = 0
    limit = None if max_seconds is None else int(max_seconds * sample_rate)
    try:
        if not container.streams.audio:
            raise InputMediaError(f"{path}: the file has no audio stream")
        stream = container.streams.audio[0]
        # planar float at the target rate, channels kept: averaged here (FFmpeg's own downmix is -3 dB per channel)
        resampler = av.AudioResampler(format="fltp", layout=None, rate=sample_rate)
        for frame in container.decode(stream):
            for out in resampler.resample(frame):
                arr = out.to_ndarray().mean(axis=0)
                chunks.append(arr)
                total += arr.size
            if limit is not None and total >= limit:
                break
        else:
            for out in resampler.resample(None):
                chunks.append(out.to_ndarray().mean(axis=0))
    except av.error.FFmpegError as exc:
        if not chunks:
            raise InputMediaError(f"{path}: the audio stream cannot be decoded ({exc})") from exc
        log.warning("%s: decoding stopped early (%s); keeping %.2f s", path, exc, total / sample_rate)
    finally:
        container.close()
    audio = np.concatenate(chunks).astype(np.float32) if chunks else np.zeros(0, np.float32)
    return audio[:limit] if limit is not None else audio


def resample_audio(audio: np.ndarray, src_rate: int, dst_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Band-limited polyphase resampling of ``(S,)`` audio; returns float32."""
    from scipy.signal import resample_poly

    if src_rate == dst_rate:
        return np.asarray(audio, dtype=np.float32)
    g = gcd(int(src_rate), int(dst_rate))
    return resample_poly(np.asarray(audio, dtype=np.float64), dst_rate // g, src_rate // g).astype(np.float32)


def speech_rms(audio: np.ndarray, sample_rate: int = SAMPLE_RATE, frame_s: float = 0.02) -> float:
    """RMS over the louder (speech) frames: frames within 30 dB of the 95th-percentile frame energy."""
    hop = max(1, int(frame_s * sample_rate))
    n = audio.size // hop
    if n == 0:
        return float(np.sqrt(np.mean(np.square(audio, dtype=np.float64)))) if audio.size else 0.0
    energy = np.mean(np.square(audio[: n * hop].reshape(n, hop), dtype=np.float64), axis=1)
    ref = np.percentile(energy, 95)
    if ref <= 0:
        return 0.0
    active = energy[energy >= ref * 1e-3]
    return float(np.sqrt(active.mean()))


def normalise_loudness(audio: np.ndarray, target_dbfs: float = -23.0, max_gain_db: float = 40.0,
                       sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """Scale audio so that its speech RMS is ``target_dbfs`` (gain capped; peaks limited to +-1).

    Silence stays silence: the gain is capped at ``max_gain_db`` and an all-zero input is returned as is.
    """
    audio = np.asarray(audio, dtype=np.float32)
    rms = speech_rms(audio, sample_rate)
    if rms <= 1e-9:
        return audio.copy()
    gain_db = min(max_gain_db, target_dbfs - 20.0 * np.log10(rms))
    out = audio * np.float32(10.0 ** (gain_db / 20.0))
    peak = float(np.abs(out).max())
    if peak > 1.0:
        out /= peak
    return out.astype(np.float32)
