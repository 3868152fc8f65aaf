"""Phone features from pocketsphinx forced alignment: one-hot ARPAbet phones at 50 fps.

With a transcript, the words are force-aligned (pocketsphinx's two-pass phone alignment; words missing
from its dictionary get a pronunciation from espeak-ng's phonemiser). Without one, pocketsphinx's
recogniser writes a transcript first, which is then aligned. Frames outside any phone, and all frames
when alignment fails, are ``SIL``.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass

import numpy as np

from psfa.audio.alignment import run_alignment
from psfa.audio.decode import SAMPLE_RATE, normalise_loudness
from psfa.audio.espeak import get_engine
from psfa.audio.frames import FEATURE_FPS, num_feature_frames
from psfa.audio.transcript import normalise_transcript

log = logging.getLogger(__name__)

#: The 39 CMU dictionary phones and silence, in feature order.
PHONES = ("AA", "AE", "AH", "AO", "AW", "AY", "B", "CH", "D", "DH", "EH", "ER", "EY", "F", "G", "HH", "IH",
          "IY", "JH", "K", "L", "M", "N", "NG", "OW", "OY", "P", "R", "S", "SH", "T", "TH", "UH", "UW", "V",
          "W", "Y", "Z", "ZH", "SIL")
_INDEX = {p: k for k, p in enumerate(PHONES)}

# espeak-ng English mnemonics -> ARPAbet (for words not in the CMU dictionary).
_ESPEAK_TO_ARPA = {
    "p": "P", "b": "B", "t": "T", "d": "D", "k": "K", "g": "G", "m": "M", "n": "N", "N": "NG", "f": "F",
    "v": "V", "T": "TH", "D": "DH", "s": "S", "z": "Z", "S": "SH", "Z": "ZH", "tS": "CH", "dZ": "JH",
    "h": "HH", "l": "L", "r": "R", "w": "W", "j": "Y", "t#": "T", "d#": "D",
    "a": "AE", "aa": "AA", "A:": "AA", "A@": "AA R", "a#": "AH", "@": "AH", "@2": "AH", "@5": "AH",
    "@L": "AH L", "3": "ER", "3:": "ER", "V": "AH", "E": "EH", "e": "EH", "eI": "EY", "i": "IY", "i:": "IY",
    "I": "IH", "I#": "IH", "I2": "IH", "i@": "IY AH", "i@3": "IY ER", "0": "AA", "O": "AO", "O:": "AO",
    "O@": "AO R", "o@": "AO R", "OI": "OY", "oU": "OW", "u:": "UW", "U": "UH", "U@": "UH R", "aI": "AY",
    "aU": "AW", "e@": "EH R", "I@": "IH R", "aI@": "AY ER", "aU@": "AW ER", "l/": "L", "r-": "R",
}


@dataclass(frozen=True)
class PhonesConfig:
    """``dither``: noise (full scale) added before decoding; pocketsphinx fails on exact digital silence."""

    dither: float = 1e-4
    seed: int = 0


def espeak_pronunciation(word: str) -> str | None:
    """ARPAbet pronunciation of ``word`` from espeak-ng's phonemiser (``None`` if it yields nothing)."""
    parts = [get_engine().text_to_phonemes(word)]
    arpa = []
    for ph in " ".join(parts).split():
        ph = ph.strip("',%=")
        mapped = _ESPEAK_TO_ARPA.get(ph) or _ESPEAK_TO_ARPA.get(ph.rstrip(":"))
        if mapped:
            arpa.extend(mapped.split())
    return " ".join(arpa) or None


class Phones:
    """One-hot phones at 50 fps (``dim`` 40, see :data:`PHONES`)."""

    fps = FEATURE_FPS
    EXTRACTOR = "pocketsphinx's US English acoustic model and dictionary (BSD-style licence)"

    def __init__(self, config: PhonesConfig | None = None, **kw) -> None:
        self.cfg = config or PhonesConfig(**kw)
        self.name = "phones"
        self.dim = len(PHONES)
        self.silence = np.zeros(self.dim, np.float32)
        self.silence[_INDEX["SIL"]] = 1.0
        self._aligner = None
        self._recogniser = None

    def config(self) -> dict:
        return {"name": self.name, **asdict(self.cfg)}

    # pocketsphinx ------------------------------------------------------------------------------
    def _pcm(self, audio: np.ndarray) -> bytes:
        a = normalise_loudness(np.asarray(audio, dtype=np.float32))
        if self.cfg.dither > 0:
            a = a + np.random.default_rng(self.cfg.seed).normal(0.0, self.cfg.dither, a.size).astype(np.float32)
        return (np.clip(a, -1.0, 1.0) * 32767.0).astype("<i2").tobytes()

    def _decoder(self, align: bool):
        from pocketsphinx import Decoder

        if align:
            if self._aligner is None:
                self._aligner = Decoder(bestpath=False, loglevel="FATAL")
            return self._aligner
        if self._recogniser is None:
            self._recogniser = Decoder(loglevel="FATAL")
        return self._recogniser

    def recognise(self, audio: np.ndarray) -> str:
        """pocketsphinx ASR of ``audio`` (16 kHz); ``""`` when nothing is recognised."""
        dec = self._decoder(align=False)
        dec.start_utt()
        dec.process_raw(self._pcm(audio), full_utt=True)
        dec.end_utt()
        hyp = dec.hyp()
        return hyp.hypstr if hyp is not None else ""

    def align(self, audio: np.ndarray, transcript: str) -> list[tuple[str, float, float]]:
        """Forced phone alignment: ``[(ARPAbet phone, start_s, end_s)]``; ``[]`` when it fails."""
        words = normalise_transcript(transcript).split()
        if not words:
            return []
        dec = self._decoder(align=True)
        for w in set(words):
            if dec.lookup_word(w) is None:
                pron = espeak_pronunciation(w)
                if pron is None:
                    log.warning("no pronunciation for %r; dropping it from the alignment", w)
                    words = [x for x in words if x != w]
                    continue
                dec.add_word(w, pron, True)
        if not words:
            return []
        alignment = run_alignment(dec, words, self._pcm(audio))
        if alignment is None:
            return []
        return [(p.name, p.start / 100.0, (p.start + p.duration) / 100.0) for p in alignment.phones()]

    def __call__(self, audio: np.ndarray, transcript: str | None = None) -> np.ndarray:
        audio = np.asarray(audio, dtype=np.float32).reshape(-1)
        text = transcript if transcript and transcript.strip() else self.recognise(audio)
        phones = self.align(audio, text) if text else []
        if not phones and transcript:
            log.warning("alignment to the transcript failed; trying the recognised words")
            text = self.recognise(audio)
            phones = self.align(audio, text) if text else []
        return phones_to_frames(phones, num_feature_frames(audio.size))


def phones_to_frames(phones: list[tuple[str, float, float]], frames: int) -> np.ndarray:
    """One-hot ``(frames, 40)``: frame k takes the phone covering its centre ``(k + 0.5) / 50`` s."""
    out = np.zeros((frames, len(PHONES)), np.float32)
    labels = np.full(frames, _INDEX["SIL"])
    centres = (np.arange(frames) + 0.5) / FEATURE_FPS
    for name, start, end in phones:
        k = _INDEX.get(name.upper().rstrip("012"), _INDEX["SIL"])
        labels[(centres >= start) & (centres < end)] = k
    out[np.arange(frames), labels] = 1.0
    return out


__all__ = ["PHONES", "Phones", "PhonesConfig", "espeak_pronunciation", "phones_to_frames", "SAMPLE_RATE"]
