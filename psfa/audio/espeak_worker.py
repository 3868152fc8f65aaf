"""The libespeak-ng side of :mod:`psfa.audio.espeak`: ctypes bindings and a speech worker process.

Kept free of numpy and the rest of PSFA so the worker starts in a few tens of milliseconds.
``python -m psfa.audio.espeak_worker REQUESTS.json WORKERS`` initialises the library once, then forks
one child per request (WORKERS at a time): every child starts from the library's pristine state, so
an utterance depends on its text and voice only. A child writes ``<k>.pcm`` (int16, native order)
and ``<k>.json`` (sample rate and events) next to the requests file.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import json
import os
import sys
import threading

_AUDIO_OUTPUT_SYNCHRONOUS = 2
_INIT_PHONEME_EVENTS = 0x0001
_INIT_DONT_EXIT = 0x8000
_POS_CHARACTER = 1
EV_END_LIST, EV_WORD, EV_PHONEME = 0, 1, 7
_PARAM_RATE, _PARAM_VOLUME, _PARAM_PITCH, _PARAM_RANGE, _PARAM_WORDGAP = 1, 2, 3, 4, 7


class _Event(ctypes.Structure):
    _fields_ = [("type", ctypes.c_int), ("unique_identifier", ctypes.c_uint), ("text_position", ctypes.c_int),
                ("length", ctypes.c_int), ("audio_position", ctypes.c_int), ("sample", ctypes.c_int),
                ("user_data", ctypes.c_void_p), ("id", ctypes.c_char * 8)]


_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.POINTER(_Event))


class EspeakUnavailable(RuntimeError):
    pass


class RawEngine:
    """libespeak-ng in synchronous mode with phoneme events (one per process)."""

    def __init__(self) -> None:
        path = ctypes.util.find_library("espeak-ng") or "libespeak-ng.so.1"
        try:
            lib = ctypes.CDLL(path)
        except OSError as exc:
            raise EspeakUnavailable("libespeak-ng is not installed (Debian: apt-get install espeak-ng)") from exc
        lib.espeak_Initialize.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_char_p, ctypes.c_int]
        lib.espeak_Synth.argtypes = [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint, ctypes.c_int, ctypes.c_uint,
                                     ctypes.c_uint, ctypes.c_void_p, ctypes.c_void_p]
        lib.espeak_SetVoiceByName.argtypes = [ctypes.c_char_p]
        lib.espeak_SetParameter.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int]
        lib.espeak_TextToPhonemes.restype = ctypes.c_char_p
        lib.espeak_TextToPhonemes.argtypes = [ctypes.POINTER(ctypes.c_char_p), ctypes.c_int, ctypes.c_int]
        self.lib = lib
        self.sample_rate = int(lib.espeak_Initialize(_AUDIO_OUTPUT_SYNCHRONOUS, 0, None,
                                                     _INIT_PHONEME_EVENTS | _INIT_DONT_EXIT))
        if self.sample_rate <= 0:
            raise EspeakUnavailable("libespeak-ng failed to initialise (espeak-ng-data missing?)")
        self.lock = threading.Lock()
        self._pcm: list[bytes] = []
        self._events: list[list] = []
        self._callback = _CALLBACK(self._on_synth)  # keep a reference: ctypes must not free it
        lib.espeak_SetSynthCallback(self._callback)

    def _on_synth(self, wav, n, events) -> int:
        if n > 0:
            self._pcm.append(ctypes.string_at(wav, n * 2))
        i = 0
        while events[i].type != EV_END_LIST:
            e = events[i]
            if e.type in (EV_WORD, EV_PHONEME):
                ident = bytes(e.id).split(b"\0")[0].decode("ascii", "replace") if e.type == EV_PHONEME else ""
                self._events.append([e.type, e.sample, e.text_position, e.length, ident])
            i += 1
        return 0

    def set_voice(self, voice: dict) -> None:
        if self.lib.espeak_SetVoiceByName(voice["name"].encode()) != 0:
            raise EspeakUnavailable(f"espeak-ng has no voice {voice['name']!r}")
        for param, key in ((_PARAM_RATE, "rate"), (_PARAM_PITCH, "pitch"), (_PARAM_RANGE, "range"),
                           (_PARAM_WORDGAP, "word_gap")):
            self.lib.espeak_SetParameter(param, int(voice[key]), 0)
        self.lib.espeak_SetParameter(_PARAM_VOLUME, 100, 0)

    def synth_raw(self, text: str, voice: dict) -> tuple[bytes, list[list]]:
        """Speak ``text``: (int16 PCM bytes, events ``[type, sample, text_position, length, phoneme]``)."""
        data = text.encode("utf-8")
        with self.lock:
            self.set_voice(voice)
            self._pcm, self._events = [], []
            rc = self.lib.espeak_Synth(data, len(data) + 1, 0, _POS_CHARACTER, 0, 0, None, None)
            pcm, events = b"".join(self._pcm), self._events
            self._pcm, self._events = [], []
        if rc != 0:
            raise RuntimeError(f"espeak_Synth failed with code {rc}")
        return pcm, events

    def text_to_phonemes(self, text: str, voice: str = "en-us") -> str:
        """espeak-ng mnemonics of ``text``, space separated (no audio is made)."""
        with self.lock:
            self.lib.espeak_SetVoiceByName(voice.encode())
            buf = ctypes.c_char_p(text.encode())
            parts = []
            while buf.value:
                out = self.lib.espeak_TextToPhonemes(ctypes.byref(buf), 0, ord(" ") << 8)
                if not out:
                    break
                parts.append(out.decode("ascii", "replace"))
        return " ".join(parts)


def _child(engine: RawEngine, request: dict, folder: str, k: int) -> None:
    pcm, events = engine.synth_raw(request["text"], request["voice"])
    base = os.path.join(folder, str(k))
    with open(base + ".pcm.tmp", "wb") as f:
        f.write(pcm)
    with open(base + ".json.tmp", "w") as f:
        json.dump({"sample_rate": engine.sample_rate, "events": events}, f)
    os.replace(base + ".pcm.tmp", base + ".pcm")
    os.replace(base + ".json.tmp", base + ".json")


def main(argv: list[str]) -> int:
    requests_path, workers = argv[0], max(1, int(argv[1]))
    with open(requests_path) as f:
        requests = json.load(f)
    folder = os.path.dirname(os.path.abspath(requests_path))
    engine = RawEngine()  # initialised once; never synthesises in this process
    running: list[int] = []
    failed = 0
    for k, request in enumerate(requests):
        while len(running) >= workers:
            _, status = os.waitpid(running.pop(0), 0)
            failed += os.waitstatus_to_exitcode(status) != 0
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                _child(engine, request, folder, k)
            except BaseException as exc:  # noqa: BLE001 - reported through the exit code
                sys.stderr.write(f"espeak worker: request {k}: {exc}\n")
                code = 1
            os._exit(code)
        running.append(pid)
    for pid in running:
        _, status = os.waitpid(pid, 0)
        failed += os.waitstatus_to_exitcode(status) != 0
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
