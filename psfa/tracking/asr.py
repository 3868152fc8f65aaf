"""Speech recognition with pocketsphinx (en-us model inside the wheel), for same-sentence pairing.

Quality is modest (pocketsphinx's generic LM); the transcript only needs to be equal for two
recordings of the same sentence, and word times let a recording's transcript be cut into clips.
"""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)

_FILLER = re.compile(r"^(<.*>|\[.*\]|\+\+.*\+\+)$")


@dataclass
class Transcript:
    """``text`` and ``words`` as ``(word, start_s, end_s)``."""

    text: str
    words: list[tuple[str, float, float]] = field(default_factory=list)


def chunk_bounds(audio: np.ndarray, sample_rate: int, chunk_s: float, search_s: float = 2.0) -> list[int]:
    """Sample indices cutting ``audio`` into pieces of about ``chunk_s``, each cut at the quietest
    20 ms within ``search_s`` of the nominal boundary (so no word is cut in two, if there is a pause)."""
    n = len(audio)
    bounds = [0]
    hop = sample_rate // 50
    while n - bounds[-1] > chunk_s * sample_rate * 1.5:
        centre = bounds[-1] + int(chunk_s * sample_rate)
        lo, hi = centre - int(search_s * sample_rate), min(n, centre + int(search_s * sample_rate))
        frames = audio[lo : hi - (hi - lo) % hop].reshape(-1, hop)
        bounds.append(lo + int(np.argmin((frames.astype(np.float64) ** 2).mean(axis=1))) * hop + hop // 2)
    bounds.append(n)
    return bounds


def transcribe(audio: np.ndarray, sample_rate: int = 16000, chunk_s: float = 20.0) -> Transcript:
    """Recognise ``(S,)`` float mono audio at 16 kHz (about 0.4x real time on one core here).

    Long audio is decoded in pieces of about ``chunk_s`` cut at quiet points (:func:`chunk_bounds`).
    """
    from pocketsphinx import Decoder

    if sample_rate != 16000:
        raise ValueError("pocketsphinx's en-us model needs 16 kHz audio")
    decoder = Decoder(samprate=16000, loglevel="FATAL")
    pcm = (np.clip(audio, -1.0, 1.0) * 32767).astype(np.int16)
    words: list[tuple[str, float, float]] = []
    bounds = chunk_bounds(audio, sample_rate, chunk_s)
    for start, end in zip(bounds[:-1], bounds[1:]):
        chunk = pcm[start:end]
        if chunk.size < sample_rate // 10:
            continue
        decoder.start_utt()
        decoder.process_raw(chunk.tobytes(), no_search=False, full_utt=True)
        decoder.end_utt()
        offset = start / sample_rate
        for seg in decoder.seg():
            word = re.sub(r"\(\d+\)$", "", seg.word)
            if not word or _FILLER.match(word):
                continue
            words.append((word, offset + seg.start_frame / 100.0, offset + (seg.end_frame + 1) / 100.0))
    return Transcript(text=" ".join(w for w, _, _ in words), words=words)


def words_between(words: list[tuple[str, float, float]], start_s: float, end_s: float) -> str:
    """The words whose middle lies in ``[start_s, end_s)``, joined by spaces."""
    return " ".join(w for w, a, b in words if start_s <= 0.5 * (a + b) < end_s)
