"""Speech from CMU Flite with exact phone timings: voices built from recordings of real speakers.

espeak-ng is a formant synthesiser: every one of its voices is the same rule-made source. Flite's
``slt``, ``rms`` and ``awb`` are statistical parametric (clustergen) voices and ``kal16`` a diphone
voice, each built from one real speaker's recordings (CMU ARCTIC and the CMU Kal diphones, BSD-style
licence like Flite itself), so their spectra and timing are closer to a real voice. The ``flite``
program (Debian package ``flite``) is run once per utterance; ``-psdur`` prints every segment with its
end time, which covers a stop's closure and release as a forced aligner would. Flite is
deterministic: the same text and voice give the same samples.

Phone names are CMU ARPAbet; :data:`TO_ESPEAK` renames them to the espeak-ng mnemonics of
:mod:`psfa.data.visemes`, so the articulation model reads both engines alike. Flite prints no word
times, so an utterance's ``words`` is empty and every phone's ``word`` is -1.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import wave
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from psfa.audio.espeak import Phoneme, Utterance
from psfa.errors import UserError

#: Voices of Debian's flite 2.2 with a 16 kHz output (``kal`` is 8 kHz, ``awb_time`` says the time).
VOICES = ("slt", "rms", "awb", "kal16")
#: Of :data:`VOICES`, those recorded by a female speaker.
FEMALE = frozenset({"slt"})

#: CMU ARPAbet (Flite's phone set) -> espeak-ng mnemonic of the same sound.
TO_ESPEAK = {
    "aa": "A:", "ae": "a", "ah": "V", "ao": "O:", "aw": "aU", "ax": "@", "axr": "3", "ay": "aI",
    "eh": "E", "er": "3:", "ey": "eI", "ih": "I", "iy": "i:", "ow": "oU", "oy": "OI", "uh": "U",
    "uw": "u:", "b": "b", "ch": "tS", "d": "d", "dh": "D", "f": "f", "g": "g", "hh": "h", "jh": "dZ",
    "k": "k", "l": "l", "m": "m", "n": "n", "ng": "N", "p": "p", "r": "r", "s": "s", "sh": "S",
    "t": "t", "th": "T", "v": "v", "w": "w", "y": "j", "z": "z", "zh": "Z", "pau": "_", "h#": "_",
}


@dataclass(frozen=True)
class FliteVoice:
    """Flite voice settings: ``name`` one of :data:`VOICES`; ``stretch`` > 1 speaks slower;
    ``f0_mean`` the target mean pitch in Hz (0 keeps the voice's own)."""

    name: str = "slt"
    stretch: float = 1.0
    f0_mean: int = 0


def parse_segments(text: str) -> list[tuple[str, float]]:
    """``-psdur`` output (``pau:0.195 p:0.280 ...``) -> ``[(phone, end_seconds), ...]``."""
    out = []
    for token in text.split():
        name, sep, end = token.rpartition(":")
        if sep and name:
            try:
                out.append((name, float(end)))
            except ValueError:
                continue
    return out


def phonemes_from_segments(segments: list[tuple[str, float]], duration: float) -> list[Phoneme]:
    """Segments with end times -> espeak-named :class:`Phoneme` intervals (clipped to ``duration``)."""
    phonemes, start = [], 0.0
    for name, end in segments:
        end = min(end, duration)
        if end > start:
            phonemes.append(Phoneme(name=TO_ESPEAK.get(name, "@"), start=start, end=end, word=-1))
        start = max(start, end)
    return phonemes


def _read_wav(path: str) -> tuple[np.ndarray, int]:
    with wave.open(path, "rb") as w:
        if w.getsampwidth() != 2:
            raise UserError(f"flite wrote {8 * w.getsampwidth()}-bit audio; expected 16-bit", code="missing-dependency")
        pcm = np.frombuffer(w.readframes(w.getnframes()), dtype=np.int16)
        channels, rate = w.getnchannels(), w.getframerate()
    audio = pcm.reshape(-1, channels).mean(axis=1) if channels > 1 else pcm
    return audio.astype(np.float32) / 32768.0, rate


def synth(text: str, voice: FliteVoice = FliteVoice()) -> Utterance:
    """Speak ``text`` with ``voice``; raises :class:`UserError` when flite is missing or fails."""
    exe = shutil.which("flite")
    if exe is None:
        raise UserError("flite is not installed (Debian package 'flite')", code="missing-dependency")
    if voice.name not in VOICES:
        raise ValueError(f"unknown flite voice {voice.name!r}; choose one of {', '.join(VOICES)}")
    with tempfile.TemporaryDirectory(prefix="psfa-flite-") as tmp:
        wav = os.path.join(tmp, "out.wav")
        cmd = [exe, "-voice", voice.name, "-psdur", "--setf", f"duration_stretch={voice.stretch:.4f}"]
        if voice.f0_mean > 0:
            cmd += ["--setf", f"int_f0_target_mean={int(voice.f0_mean)}"]
        proc = subprocess.run([*cmd, "-t", text, "-o", wav], capture_output=True, text=True)
        if proc.returncode != 0 or not os.path.exists(wav):
            detail = (proc.stderr or proc.stdout or "no output").strip().splitlines()[-1:] or ["no output"]
            raise UserError(f"flite failed on {text[:40]!r} ({voice.name}): {detail[0]}", code="missing-dependency")
        audio, rate = _read_wav(wav)
    phonemes = phonemes_from_segments(parse_segments(proc.stdout), audio.size / rate)
    return Utterance(audio=audio, sample_rate=rate, phonemes=phonemes, words=[])


def synth_many(items: list[tuple[str, FliteVoice]], workers: int | None = None) -> list[Utterance]:
    """Speak ``(text, voice)`` pairs, ``workers`` flite processes at a time; results in input order."""
    workers = max(1, workers or os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(lambda item: synth(*item), items))
