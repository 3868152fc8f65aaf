"""The voice-gap classifier: near 1 for corpora it can tell apart, near 0.5 for ones it cannot."""

from __future__ import annotations

import numpy as np

from psfa.bench.voice_gap import BLOCKS, voice_gap


def _clips(rng: np.random.Generator, shift: np.ndarray, n: int = 12) -> list[np.ndarray]:
    return [rng.normal(size=(40, 136)).astype(np.float32) + shift for _ in range(n)]


def test_separable_corpora_score_high_and_alike_corpora_near_chance() -> None:
    rng = np.random.default_rng(1)
    real = _clips(rng, 0.0)
    far = np.zeros(136, np.float32)
    far[50] = 4.0  # one speech-embedding feature sets them apart
    got = voice_gap(real, {"alike": _clips(rng, 0.0), "far": _clips(rng, far)}, repeats=3)
    assert set(got["far"]) == set(BLOCKS)
    assert got["far"]["speechemb"] > 0.9 and got["far"]["both"] > 0.9
    assert got["far"]["logmel"] < 0.65  # the log-mel block does not hold the difference
    assert all(0.35 < v < 0.65 for v in got["alike"].values())
