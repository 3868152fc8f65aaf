"""Forced alignment of speech to its transcript with pocketsphinx, and its bilabial (/p b m/) segments.

The aligner needs the transcript. Words missing from pocketsphinx's dictionary are dropped (the
alignment then skips them as noise); when nothing can be aligned an empty list comes back.

pocketsphinx holds the GIL for the whole decode (a 4 s clip: about 0.9 s during which no other thread of
the process runs): a process that serves requests while it aligns uses :class:`AlignerProcess`.
"""

from __future__ import annotations

import logging
import os
import pickle
import re
import subprocess
import sys
import threading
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
    """:func:`align_phones` in a child process of its own (``python -m psfa.audio.alignment``: numpy and
    pocketsphinx, about 80 MiB, none of the caller's modules), one decode at a time, so that the
    caller's other threads -- an API's event loop -- keep running while pocketsphinx holds the child's
    GIL. Call it as :func:`align_phones`; a child that died is started again on the next call;
    :meth:`close` it at shutdown. Requests and answers are pickles over the child's stdin and a pipe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._proc: subprocess.Popen | None = None

    def _child(self) -> subprocess.Popen:
        if self._proc is None or self._proc.poll() is not None:
            self._proc = subprocess.Popen([sys.executable, "-m", "psfa.audio.alignment"], stdin=subprocess.PIPE,
                                          stdout=subprocess.PIPE)
        return self._proc

    def __call__(self, audio: np.ndarray, transcript: str) -> list[PhoneSegment]:
        with self._lock:
            proc = self._child()
            assert proc.stdin is not None and proc.stdout is not None
            try:
                pickle.dump((np.asarray(audio, np.float32), transcript), proc.stdin)
                proc.stdin.flush()
                ok, value = pickle.load(proc.stdout)
            except (OSError, EOFError, pickle.UnpicklingError) as e:
                proc.kill()
                raise RuntimeError(f"the alignment process failed: {e}") from e
        if not ok:
            raise RuntimeError(f"alignment failed in its process: {value}")
        return value

    def warm(self) -> None:
        """Start the child and load pocketsphinx's models in it (an alignment of a short silence); a
        failure is logged (the first real call reports it to its caller)."""
        try:
            self(np.zeros(1600, np.float32), "a")
        except RuntimeError as e:
            log.warning("the alignment process did not warm up: %s", e)

    def close(self) -> None:
        with self._lock:
            if self._proc is not None and self._proc.poll() is None:
                assert self._proc.stdin is not None
                self._proc.stdin.close()  # the child's loop ends at end of input
                try:
                    self._proc.wait(10)
                except subprocess.TimeoutExpired:
                    self._proc.kill()
            self._proc = None


def _serve(requests, answers) -> None:
    """The child's loop: ``(audio, transcript)`` pickles in, ``(True, phones)`` or ``(False, message)`` out."""
    while True:
        try:
            audio, transcript = pickle.load(requests)
        except EOFError:
            return
        try:
            answer: tuple = (True, align_phones(audio, transcript))
        except (RuntimeError, ValueError, OSError) as e:  # the caller raises it; the child serves on
            answer = (False, f"{type(e).__name__}: {e}")
        pickle.dump(answer, answers)
        answers.flush()


if __name__ == "__main__":
    # answers go out on a copy of stdout; fd 1 itself goes to stderr, so that nothing the libraries
    # print can land inside a pickle; the loop is the package module's (its PhoneSegment, not __main__'s)
    from psfa.audio import alignment

    out = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    alignment._serve(sys.stdin.buffer, out)
