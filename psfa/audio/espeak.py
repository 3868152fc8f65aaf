"""libespeak-ng through ctypes: speech plus exact phoneme and word timings.

The library is initialised in synchronous mode with phoneme events; a synth callback collects the
samples and the PHONEME / WORD events, whose ``sample`` field gives the exact sample position (at the
library's 22.05 kHz). libespeak-ng keeps one global state per process and carries some of it from
one utterance to the next; :func:`synth` / :func:`synth_many` run each utterance in a fresh forked
child so that results are reproducible. :func:`get_engine` (in process) is for phonemisation only.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import json
import os
import threading
from dataclasses import dataclass

import numpy as np

from psfa.errors import UserError

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS = 0x0001
_INIT_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
_EV_END_LIST, _EV_WORD, _EV_PHONEME = 0, 1, 7
_PARAM_RATE, _PARAM_VOLUME, _PARAM_PITCH, _PARAM_RANGE, _PARAM_WORDGAP = 1, 2, 3, 4, 7


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint), ("text_position", ctypes.c_int),
                ("length", ctypes.c_int), ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", ctypes.c_char * 8)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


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
    word: int  # index of the word it belongs to (-1 for pauses before the first word)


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


class EspeakEngine:
    """One handle on libespeak-ng (use :func:`get_engine`)."""

    def __init__(self) -> None:
        path = ctypes.util.find_library("espeak-ng") or "libespeak-ng.so.1"
        try:
            self._lib = ctypes.CDLL(path)
        except OSError as exc:
            raise UserError("libespeak-ng is not installed (Debian: apt-get install espeak-ng)", code="missing-dependency") from exc
        lib = self._lib
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int, ctypes.c_uint,
                                     ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        self.sample_rate = int(lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None,
                                                     _INIT_PHONEME_EVENTS | _INIT_DONT_EXIT))
        if self.sample_rate <= 0:
            raise UserError("libespeak-ng failed to initialise (espeak-ng-data missing?)", code="missing-dependency")
        self._lock = threading.Lock()
        self._chunks: list[np.ndarray] = []
        self._events: list[tuple[int, int, int, int, bytes]] = []
        self._callback = _CALLBACK(self._on_synth)  # keep a reference: ctypes must not free it
        lib.espeak_SetSynthCallback(self._callback)

    def _on_synth(self, wav, n, events) -> int:
        if n > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        i = 0
        while events[i].type != _EV_END_LIST:
            e = events[i]
            if e.type in (_EV_WORD, _EV_PHONEME):
                self._events.append((e.type, e.sample, e.text_position, e.length, bytes(e.id)))
            i += 1
        return 0

    def synth(self, text: str, voice: Voice = Voice()) -> Utterance:
        """Speak ``text``; return audio at :attr:`sample_rate` with phoneme and word timings."""
        data = text.encode("utf-8")
        with self._lock:
            if self._lib.espeak_SetVoiceByName(voice.name.encode()) != 0:
                raise UserError(f"espeak-ng has no voice {voice.name!r}")
            for param, value in ((_PARAM_RATE, voice.rate), (_PARAM_PITCH, voice.pitch),
                                 (_PARAM_RANGE, voice.range), (_PARAM_WORDGAP, voice.word_gap), (_PARAM_VOLUME, 100)):
                self._lib.espeak_SetParameter(param, int(value), 0)
            self._chunks, self._events = [], []
            rc = self._lib.espeak_Synth(data, len(data) + 1, 0, _POS_CHARACTER, 0, 0, None, None)
            chunks, events = self._chunks, self._events
            self._chunks, self._events = [], []
        if rc != 0:
            raise RuntimeError(f"espeak_Synth failed with code {rc}")
        audio = (np.concatenate(chunks).astype(np.float32) / 32768.0) if chunks else np.zeros(0, np.float32)
        sr = float(self.sample_rate)
        starts: list[tuple[str, float, int]] = []
        words: list[tuple[str, float]] = []
        for etype, sample, pos, length, ident in events:
            if etype == _EV_WORD:
                word = data[max(pos - 1, 0): max(pos - 1, 0) + length].decode("utf-8", "replace")
                words.append((word, sample / sr))
            else:
                starts.append((ident.split(b"\0")[0].decode("ascii", "replace"), sample / sr, len(words) - 1))
        starts = attach_closures(starts, audio, self.sample_rate)
        phonemes = []
        for k, (name, start, word) in enumerate(starts):
            end = starts[k + 1][1] if k + 1 < len(starts) else audio.size / sr
            if end > start:
                phonemes.append(Phoneme(name=name, start=start, end=end, word=word))
        return Utterance(audio=audio, sample_rate=self.sample_rate, phonemes=phonemes, words=words)


#: Stop consonants: espeak-ng's event marks the release; the closure is the silence before it.
STOPS = frozenset({"p", "b", "t", "d", "k", "g", "t#", "d#", "tS", "dZ"})


def attach_closures(starts: list[tuple[str, float, int]], audio: np.ndarray, sample_rate: int,
                    max_closure: float = 0.12, floor_db: float = 35.0) -> list[tuple[str, float, int]]:
    """Move the start of each stop back to the onset of the silent closure that precedes its release.

    The closure is the run of 5 ms frames more than ``floor_db`` below the loudest frame that ends at
    the stop's event (at most ``max_closure`` long), so the phoneme covers closure + release like a
    phonetic transcription (and like a forced aligner's segmentation) does.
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
        limit = max(int(np.ceil(prev_start * sample_rate / hop)) + 1, f - int(max_closure * sample_rate / hop))
        lo = max(limit, 0)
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


@functools.cache
def get_engine() -> EspeakEngine:
    """The process-wide engine (libespeak-ng itself is a process-global singleton)."""
    return EspeakEngine()



def _synth_child(text: str, voice: Voice, out_path: str) -> None:
    utt = get_engine().synth(text, voice)
    meta = {"sample_rate": utt.sample_rate, "words": utt.words,
            "phonemes": [[p.name, p.start, p.end, p.word] for p in utt.phonemes]}
    with open(out_path + ".tmp", "wb") as f:
        np.savez(f, audio=utt.audio, meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8))
    os.replace(out_path + ".tmp", out_path)


def _read_child(out_path: str) -> Utterance:
    with np.load(out_path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        audio = z["audio"]
    return Utterance(audio=audio, sample_rate=int(meta["sample_rate"]),
                     phonemes=[Phoneme(str(n), float(a), float(b), int(w)) for n, a, b, w in meta["phonemes"]],
                     words=[(str(w), float(t)) for w, t in meta["words"]])


def synth(text: str, voice: Voice = Voice()) -> Utterance:
    """Reproducible speech: see :func:`synth_many`."""
    return synth_many([(text, voice)])[0]


def synth_many(items: list[tuple[str, Voice]], workers: int | None = None) -> list[Utterance]:
    """Synthesise ``(text, voice)`` pairs, each in a freshly forked child process; results in order.

    libespeak-ng carries state from one utterance to the next (pitch flutter, a ``rand()`` stream), so
    in one process the same text and voice give slightly different audio (timings differ by well under
    1 ms) depending on what was spoken before. A child forked from a process that never synthesised
    starts from the library's initial state, so the output depends on ``(text, voice)`` only. The
    children run ``workers`` at a time (default: the number of CPUs). POSIX only.
    """
    import tempfile

    workers = max(1, workers or os.cpu_count() or 1)
    get_engine()  # initialise once here (never synthesise here): children inherit a pristine library
    results: list[Utterance | None] = [None] * len(items)
    with tempfile.TemporaryDirectory(prefix="psfa-espeak-") as tmp:
        running: dict[int, int] = {}
        failures: list[str] = []

        def reap_oldest() -> None:
            pid = next(iter(running))
            _, status = os.waitpid(pid, 0)
            k = running.pop(pid)
            path = os.path.join(tmp, f"{k}.npz")
            if os.waitstatus_to_exitcode(status) != 0 or not os.path.exists(path):
                failures.append(f"{items[k][0][:40]!r} ({items[k][1].name})")
            else:
                results[k] = _read_child(path)

        for k, (text, voice) in enumerate(items):
            while len(running) >= workers:
                reap_oldest()
            pid = os.fork()
            if pid == 0:  # child: synthesise and leave without running any parent cleanup
                code = 0
                try:
                    _synth_child(text, voice, os.path.join(tmp, f"{k}.npz"))
                except BaseException:  # noqa: BLE001 - reported by the parent through the exit code
                    code = 1
                os._exit(code)
            running[pid] = k
        while running:
            reap_oldest()
    if failures:
        raise RuntimeError(f"espeak-ng failed on {len(failures)} utterance(s): {', '.join(failures[:3])}")
    return results  # type: ignore[return-value]
