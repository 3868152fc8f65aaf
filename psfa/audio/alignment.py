"""Forced alignment of speech to its transcript with pocketsphinx, and its bilabial (/p b m/) segments.

The aligner needs the transcript. Words missing from pocketsphinx's dictionary are dropped (the
alignment then skips them as noise); when nothing can be aligned an empty list comes back.

pocketsphinx holds the GIL for the whole decode (a 4 s clip: about 0.9 s during which no other thread of
the process runs): a process that serves requests while it aligns uses :class:`AlignerProcess`.
"""

from __future__ import annotations

import concurrent.futures
import logging
import multiprocessing
import re
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: CMU phone set names of the bilabial consonants.
BILABIALS = ("P", "B", "M")


@dataclass(frozen=True)
class PhoneSegment:
    """One aligned phone: CMU name, start and end in seconds."""

    phone: str
    start: float
    end: float

    def frames(self, fps: float = 25.0, num_frames: int | None = None) -> tuple[int, int]:
        """Video frames ``[a, b)`` that overlap the segment (at least one frame)."""
        a = int(np.floor(self.start * fps))
        b = max(a + 1, int(np.ceil(self.end * fps)))
        if num_frames is not None:
            a, b = min(a, num_frames - 1), min(b, num_frames)
        return a, b


def _dictionary_words(decoder, text: str) -> list[str]:
    words = [w for w in re.sub(r"[^a-z' ]+", " ", text.lower()).split() if w.strip("'")]
    kept = [w for w in words if decoder.lookup_word(w) is not None]
    if len(kept) < len(words):
        log.debug("forced alignment drops %d out-of-dictionary words", len(words) - len(kept))
    return kept


def align_phones(audio: np.ndarray, transcript: str, sample_rate: int = 16000) -> list[PhoneSegment]:
    """Forced-align ``audio (S,)`` 16 kHz against ``transcript``; every phone with its time span."""
    from pocketsphinx import Decoder

    if sample_rate != 16000:
        raise ValueError("pocketsphinx's en-us model needs 16 kHz audio")
    pcm = (np.clip(np.asarray(audio, np.float32), -1.0, 1.0) * 32767).astype(np.int16).tobytes()
    alignment = None
    # the default beams first; wide beams without filler words when the grammar cannot be matched
    for options in ({}, {"beam": 1e-100, "pbeam": 1e-100, "wbeam": 1e-80, "fsgusefiller": False}):
        decoder = Decoder(samprate=16000, bestpath=False, loglevel="FATAL", **options)
        words = _dictionary_words(decoder, transcript)
        if not words:
            return []
        alignment = run_alignment(decoder, words, pcm)
        if alignment is not None:
            break
    if alignment is None:
        log.warning("forced alignment found no path through the transcript")
        return []
    out = []
    for word in alignment:
        for phone in word:
            name = re.sub(r"\(.*\)$", "", phone.name)
            if name in ("SIL", "+NSN+", "+SPN+") or name.startswith("+"):
                continue
            out.append(PhoneSegment(name, phone.start / 100.0, (phone.start + phone.duration) / 100.0))
    return out


def run_alignment(decoder, words: list[str], pcm: bytes):
    """pocketsphinx's two passes (text, then phones) over 16 kHz int16 ``pcm``: its alignment, or None."""
    try:
        decoder.set_align_text(" ".join(words))
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
        if decoder.hyp() is None:
            return None
        decoder.set_alignment()
        decoder.start_utt()
        decoder.process_raw(pcm, full_utt=True)
        decoder.end_utt()
        return decoder.get_alignment()
    except (RuntimeError, ValueError) as exc:
        log.debug("alignment pass failed: %s", exc)
        return None


def bilabial_segments(phones: list[PhoneSegment]) -> list[PhoneSegment]:
    """The /p b m/ segments of an alignment."""
    return [p for p in phones if p.phone in BILABIALS]


class AlignerProcess:
    """:func:`align_phones` in a child process of its own (spawned, one decode at a time), so that the
    caller's other threads -- an API's event loop -- keep running while pocketsphinx holds the child's
    GIL. Call it as :func:`align_phones`; :meth:`close` it at shutdown."""

    def __init__(self) -> None:
        self._pool = concurrent.futures.ProcessPoolExecutor(max_workers=1,
                                                            mp_context=multiprocessing.get_context("spawn"))

    def __call__(self, audio: np.ndarray, transcript: str) -> list[PhoneSegment]:
        return self._pool.submit(align_phones, np.asarray(audio, np.float32), transcript).result()

    def warm(self) -> concurrent.futures.Future:
        """Start the child and load pocketsphinx's models in it (an alignment of a short silence)."""
        return self._pool.submit(align_phones, np.zeros(1600, np.float32), "a")

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
