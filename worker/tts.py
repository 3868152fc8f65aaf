"""Text to speech for JSON text animations: ``espeak-ng --stdout`` decoded to 16 kHz mono float32."""

from __future__ import annotations

import logging
import shutil
import struct
import subprocess
from math import gcd

import numpy as np
from scipy.signal import resample_poly

from psfa.errors import UserError

log = logging.getLogger(__name__)

SAMPLE_RATE = 16000
REFERENCE_SENTENCE = ("The quick brown fox jumps over the lazy dog, while my big map shows five "
                      "wide valleys and a bright moon.")
"""Spoken by every style preview: pangram-like, with bilabials (b, m, p) and labiodentals (f, v)."""


class TTSError(UserError):
    code = "tts-failed"


def synthesize(text: str, voice: str = "en-us", words_per_minute: int = 160, timeout_s: float = 60.0,
               executable: str = "espeak-ng") -> np.ndarray:
    """Speak ``text`` with espeak-ng. Returns ``(S,)`` float32 in [-1, 1] at 16 kHz.

    The text goes through stdin (never the command line), so any characters are safe.
    """
    exe = shutil.which(executable)
    if exe is None:
        raise TTSError("espeak-ng is not installed on this worker (apt-get install espeak-ng)")
    text = " ".join(text.split())
    if not text:
        raise TTSError("there is no text to speak")
    try:
        proc = subprocess.run([exe, "--stdout", "-v", voice, "-s", str(words_per_minute)], input=text.encode(),
                              capture_output=True, timeout=timeout_s, check=False)
    except subprocess.TimeoutExpired:
        raise TTSError(f"espeak-ng took longer than {timeout_s:.0f} s") from None
    if proc.returncode != 0 or not proc.stdout:
        raise TTSError(f"espeak-ng failed: {proc.stderr.decode(errors='replace').strip()[:300] or proc.returncode}")
    return decode_wav(proc.stdout)


def decode_wav(data: bytes, sample_rate: int = SAMPLE_RATE) -> np.ndarray:
    """16-bit PCM WAV bytes -> mono float32 at ``sample_rate``. espeak-ng writes a placeholder data
    length when streaming to a pipe, so the samples are taken from the bytes actually present."""
    if data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise TTSError("espeak-ng did not write a WAV stream")
    pos, fmt, payload = 12, None, None
    while pos + 8 <= len(data):
        cid, size = data[pos:pos + 4], struct.unpack("<I", data[pos + 4:pos + 8])[0]
        if cid == b"fmt ":
            fmt = struct.unpack("<HHIIHH", data[pos + 8:pos + 24])
        elif cid == b"data":
            payload = data[pos + 8:]  # to the end: the declared size is a placeholder
            break
        pos += 8 + size + (size & 1)
    if fmt is None or payload is None:
        raise TTSError("espeak-ng wrote an incomplete WAV stream")
    codec, channels, rate, _, _, bits = fmt
    if codec != 1 or bits != 16:
        raise TTSError(f"unexpected espeak-ng sample format (codec {codec}, {bits} bits)")
    pcm = np.frombuffer(payload[: len(payload) - len(payload) % (2 * channels)], dtype="<i2")
    audio = (pcm.reshape(-1, channels).mean(axis=1) / 32768.0).astype(np.float32)
    if rate != sample_rate:
        g = gcd(rate, sample_rate)
        audio = resample_poly(audio, sample_rate // g, rate // g).astype(np.float32)
    return np.clip(audio, -1.0, 1.0)
