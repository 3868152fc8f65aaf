"""Per-utterance mean normalisation of feature frames over their speech frames.

A recording's channel and a voice's timbre add a fixed offset to every frame of an utterance; the lips
follow what changes. :func:`remove_speech_mean` subtracts the mean of the loud frames, weighted by each
frame's loudness so silence keeps the featurizer's silence value (the model still sees when nobody speaks).
"""

from __future__ import annotations

import numpy as np


def remove_speech_mean(frames: np.ndarray, energy: np.ndarray, silence_energy: float,
                       keep_level: bool) -> np.ndarray:
    """``frames (F, D)`` less the mean of its speech frames, scaled per frame by its loudness in ``[0, 1]``.

    ``energy (F,)`` is each frame's loudness on a log scale whose silence is ``silence_energy``; speech
    frames are those above the 30th percentile and above silence. ``keep_level`` keeps the mean over the
    feature dimensions (log-mel: the overall level), otherwise every dimension's speech mean becomes 0.
    An utterance without speech is returned as is."""
    speech = energy > max(float(np.percentile(energy, 30)), silence_energy + 1e-3)
    if not speech.any():
        return frames
    shift = frames[speech].mean(axis=0)
    if keep_level:
        shift = shift - shift.mean()
    loud = (energy - silence_energy) / max(float(np.percentile(energy, 90)) - silence_energy, 1e-6)
    return frames - np.clip(loud, 0.0, 1.0)[:, None] * shift[None]
