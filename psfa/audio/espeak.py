"""Speech from libespeak-ng with exact phoneme and word timings.

The library runs in synchronous mode with phoneme events; a synth callback collects the samples and
the PHONEME / WORD events, whose ``sample`` field is the exact sample position (at 22.05 kHz).
libespeak-ng carries some state from one utterance to the next (pitch flutter, a ``rand()`` stream),
so in one process the same text and voice give slightly different audio (timings differ by well
under 1 ms) depending on what was said before. :func:`synth` / :func:`synth_many` therefore run
every utterance in a fresh child forked by a small worker process (:mod:`psfa.audio.espeak_worker`):
the output depends on ``(text, voice)`` only, and the children use all cores.
:func:`get_engine` (in process) is for phonemisation only.
"""

from __future__ import annotations

import functools
import json
import os
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass

import numpy as np

from psfa.audio.espeak_worker import EV_WORD, EspeakUnavailable, RawEngine
from psfa.errors import UserError


@dataclass(frozen=True)
class Voice:
    """espeak-ng voice settings: ``name`` like ``"en-us+m3"``, rate in words/min, pitch and range 0-100."""

    name: str = "en-us"
    rate: int = 170
    pitch: int = 50
    range: int = 50
    word_gap: int = 0


@dataclass(frozen=True)
class Phoneme:
    """One phoneme with its interval in seconds (``end`` = start of the next event)."""

    name: str
    start: float
    end: float
    word: int  # index of the word it belongs to (-1 before the first word)


@dataclass
class Utterance:
    """Synthesised speech: ``audio (S,)`` float32 at ``sample_rate``, phonemes and word start times."""

    audio: np.ndarray
    sample_rate: int
    phonemes: list[Phoneme]
    words: list[tuple[str, float]]

    @property
    def seconds(self) -> float:
        return self.audio.size / self.sample_rate


#: Stop consonants: espeak-ng's event marks the release; the closure is the silence before it.
STOPS = frozenset({"p", "b", "t", "d", "k", "g", "t#", "d#", "tS", "dZ"})


def attach_closures(starts: list[tuple[str, float, int]], audio: np.ndarray, sample_rate: int,
                    max_closure: float = 0.12, floor_db: float = 35.0) -> list[tuple[str, float, int]]:
    """Move the start of each stop back to the onset of the silent closure that precedes its release.

    The closure is the run of 5 ms frames more than ``floor_db`` below the loudest frame that ends at
    the stop's event (up to 15 ms of burst may lie between), at most ``max_closure`` long, so the
    phoneme covers closure + release like a phonetic transcription (and a forced aligner) does.
    """
    hop = max(1, int(0.005 * sample_rate))
    n = audio.size // hop
    if n == 0:
        return starts
    energy = 10.0 * np.log10(np.mean(np.square(audio[: n * hop].reshape(n, hop), dtype=np.float64), axis=1) + 1e-12)
    quiet = energy < energy.max() - floor_db
    out = list(starts)
    for k, (name, start, word) in enumerate(starts):
        if name.strip("'%,=") not in STOPS:
            continue
        f = int(round(start * sample_rate / hop))
        prev_start = starts[k - 1][1] if k > 0 else 0.0
        lo = max(int(np.ceil(prev_start * sample_rate / hop)) + 1, f - int(max_closure * sample_rate / hop), 0)
        g = min(f, n)
        skipped = 0
        while skipped < 3 and g - 1 >= lo and not quiet[g - 1]:  # the burst may start just before the event
            g, skipped = g - 1, skipped + 1
        end_quiet = g
        while g - 1 >= lo and quiet[g - 1]:
            g -= 1
        if g < end_quiet:
            out[k] = (name, g * hop / sample_rate, word)
    return out


def build_utterance(text: str, pcm: bytes, sample_rate: int, events: list[list]) -> Utterance:
    """Turn raw worker output (int16 PCM, events) into an :class:`Utterance`."""
    audio = np.frombuffer(pcm, dtype=np.int16).astype(np.float32) / 32768.0
    data = text.encode("utf-8")
    sr = float(sample_rate)
    starts: list[tuple[str, float, int]] = []
    words: list[tuple[str, float]] = []
    for etype, sample, pos, length, ident in events:
        if etype == EV_WORD:
            p0 = max(int(pos) - 1, 0)
            words.append((data[p0:p0 + int(length)].decode("utf-8", "replace"), sample / sr))
        else:
            starts.append((ident, sample / sr, len(words) - 1))
    starts = attach_closures(starts, audio, sample_rate)
    phonemes = []
    for k, (name, start, word) in enumerate(starts):
        end = starts[k + 1][1] if k + 1 < len(starts) else audio.size / sr
        if end > start:
            phonemes.append(Phoneme(name=name, start=start, end=end, word=word))
    return Utterance(audio=audio, sample_rate=sample_rate, phonemes=phonemes, words=words)


def synth(text: str, voice: Voice = Voice()) -> Utterance:
    """Speak ``text`` reproducibly (see the module docstring)."""
    return synth_many([(text, voice)])[0]


def synth_many(items: list[tuple[str, Voice]], workers: int | None = None) -> list[Utterance]:
    """Speak ``(text, voice)`` pairs, ``workers`` at a time (default: all CPUs); results in input order."""
    if not items:
        return []
    workers = max(1, workers or os.cpu_count() or 1)
    with tempfile.TemporaryDirectory(prefix="psfa-espeak-") as tmp:
        req = os.path.join(tmp, "requests.json")
        with open(req, "w") as f:
            json.dump([{"text": t, "voice": asdict(v)} for t, v in items], f)
        env = dict(os.environ)  # the worker must import psfa even when it is not installed
        package_parent = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join(p for p in (package_parent, env.get("PYTHONPATH", "")) if p)
        proc = subprocess.run([sys.executable, "-m", "psfa.audio.espeak_worker", req, str(workers)],
                              capture_output=True, text=True, env=env)
        out = []
        for k, (text, voice) in enumerate(items):
            base = os.path.join(tmp, str(k))
            if not os.path.exists(base + ".json"):
                detail = (proc.stderr or "").strip().splitlines()[-1:] or ["no output"]
                raise UserError(f"espeak-ng failed on {text[:40]!r} ({voice.name}): {detail[0]}",
                                code="missing-dependency")
            with open(base + ".json") as f:
                meta = json.load(f)
            with open(base + ".pcm", "rb") as f:
                out.append(build_utterance(text, f.read(), int(meta["sample_rate"]), meta["events"]))
    return out


@functools.cache
def get_engine() -> RawEngine:
    """The in-process engine, for phonemisation (:meth:`RawEngine.text_to_phonemes`) only."""
    try:
        return RawEngine()
    except EspeakUnavailable as exc:
        raise UserError(str(exc), code="missing-dependency") from exc
