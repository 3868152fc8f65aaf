"""``phonectc``: frame-wise phone log-probabilities of a packaged multilingual phoneme recogniser.

The ``hama`` wheel (Apache-2.0, by its metadata; it does not name the recogniser's training data) ships
a CTC phoneme recogniser over raw 16 kHz audio (IPA phones, a word-boundary token and the CTC blank:
:data:`DIM` log-probabilities per 20 ms frame) with its own CPU engine; nothing is downloaded. Unlike
the spectral featurizers it says *which* sound is spoken, in terms that do not depend on the voice or
the microphone, and unlike :mod:`psfa.audio.phones` it needs no transcript and no forced alignment.

Its frame ``k`` of ``S`` samples (``S // 320 + 1`` frames) is taken as centred at ``20 k`` ms, so the
project's frame ``k`` (centred at ``20 k + 10`` ms, :mod:`psfa.audio.frames`) is the mean of the
recogniser's frames ``k`` and ``k + 1``, both from the run of the chunk that holds ``k``. The
log-probabilities are clipped at ``floor`` and mapped linearly onto ``[-1, 1]``.

The recogniser attends over its whole input, stops at 30 s, and its time grows faster than the input
(single-threaded here: 0.5 s for 10 s of audio, 2.2 s for 30 s). Audio therefore runs in chunks of
``chunk_s`` with ``context_s`` of real audio either side whose frames are dropped (the frames of a 10 s
clip change by 0.0007 in mean probability with 20 s more context), two chunks at a time (the engine
releases the GIL).
"""

from __future__ import annotations

import concurrent.futures
import functools
from dataclasses import asdict, dataclass

import numpy as np

from psfa.audio.decode import SAMPLE_RATE, normalise_loudness
from psfa.audio.frames import FEATURE_FPS, HOP, num_feature_frames
from psfa.errors import UserError

#: log-probabilities per frame: the recogniser's vocabulary (phones, word boundary, blank)
DIM = 191


@dataclass(frozen=True)
class PhoneCtcConfig:
    chunk_s: float = 5.0
    """Audio per recogniser run, before its context (the recogniser's time grows faster than its input)."""
    context_s: float = 1.0
    """Real audio either side of a chunk that the recogniser hears but whose frames are dropped."""
    floor: float = -16.0
    """Log-probabilities below this are clipped to it (it maps to -1; log 1 maps to +1)."""
    threads: int = 2
    """Chunks run at once (the numbers do not depend on it, so it is not part of the cache key)."""
    normalize_loudness: bool = True
    target_dbfs: float = -23.0


@functools.lru_cache(maxsize=1)
def _session():
    """The packaged recogniser (one per process; it keeps no state between runs)."""
    try:
        from hama.asr import ASRModel
    except ImportError as exc:
        raise UserError("featurizer 'phonectc' needs the 'hama' package (a dependency of psfa: pip install hama==1.7.0)",
                        code="missing-dependency") from exc
    return ASRModel().session


def recogniser_log_probs(audio: np.ndarray) -> np.ndarray:
    """``(S,)`` float32 16 kHz -> ``(S // 320 + 1, DIM)`` log-probabilities, one recogniser run (S <= 30 s)."""
    wav = np.ascontiguousarray(audio, np.float32)[None]
    log_probs, lengths = _session().run(["log_probs", "out_lengths"],
                                        {"waveform": wav, "waveform_lengths": np.array([wav.shape[1]])})
    return log_probs[0, : int(lengths[0])]


class PhoneCtc:
    """``(S,)`` 16 kHz -> ``(F, 191)`` clipped, rescaled phone log-probabilities at 50 fps (module docstring)."""

    fps = FEATURE_FPS
    EXTRACTOR = "the CTC phoneme recogniser inside the `hama` wheel (Apache-2.0; the wheel names no training data)"

    def __init__(self, config: PhoneCtcConfig | None = None, **kw) -> None:
        self.cfg = config or PhoneCtcConfig(**kw)
        if not 0 < self.cfg.chunk_s + 2 * self.cfg.context_s <= 30.0:
            raise UserError("phonectc: chunk_s + 2 context_s must lie in (0, 30] s (the recogniser's limit)")
        self.name = "phonectc"
        self.dim = DIM
        self.silence = self._features(np.zeros(2 * SAMPLE_RATE, np.float32)).mean(axis=0)

    def config(self) -> dict:
        settings = asdict(self.cfg)
        del settings["threads"]
        return {"name": self.name, **settings}

    def __call__(self, audio: np.ndarray, transcript: str | None = None) -> np.ndarray:
        audio = np.asarray(audio, dtype=np.float32).reshape(-1)
        if self.cfg.normalize_loudness:
            audio = normalise_loudness(audio, self.cfg.target_dbfs)
        return self._features(audio)

    def _features(self, audio: np.ndarray) -> np.ndarray:
        frames = num_feature_frames(audio.size)
        chunk = max(1, int(round(self.cfg.chunk_s * FEATURE_FPS))) * HOP  # samples, a whole number of frames
        context = int(round(self.cfg.context_s * FEATURE_FPS)) * HOP
        starts = list(range(0, max(audio.size, 1), chunk))

        def run(start: int) -> np.ndarray:
            """The chunk's frames: pair means of its own run's frames (so a chunk depends on no other)."""
            lo, hi = max(0, start - context), min(audio.size, start + chunk + context)
            first = (start - lo) // HOP
            lp = recogniser_log_probs(audio[lo:hi])[first : first + chunk // HOP + 1]
            return 0.5 * (lp[:-1] + lp[1:]) if len(lp) > 1 else lp

        if len(starts) == 1 or self.cfg.threads <= 1:
            parts = [run(s) for s in starts]
        else:
            with concurrent.futures.ThreadPoolExecutor(self.cfg.threads) as pool:
                parts = list(pool.map(run, starts))
        centred = np.concatenate(parts, axis=0)[:frames]
        if centred.shape[0] < frames:  # the last frame's later half lies past the audio
            centred = np.concatenate([centred, np.repeat(centred[-1:], frames - centred.shape[0], axis=0)], axis=0)
        floor = self.cfg.floor
        return (1.0 + 2.0 * np.maximum(centred, floor) / -floor).astype(np.float32)
