"""Training-time audio augmentation keeps length and timing and degrades as configured."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.audio import augment as A


def _speechlike(seconds: float = 2.0, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(16000 * seconds)) / 16000
    env = (np.sin(2 * np.pi * 3 * t) > 0).astype(np.float32)  # syllable-rate bursts
    return (0.2 * env * (np.sin(2 * np.pi * 180 * t) + 0.3 * rng.standard_normal(t.size))).astype(np.float32)


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x, dtype=np.float64))))


@pytest.mark.parametrize("snr", [0.0, 10.0, 20.0])
@pytest.mark.parametrize("kind", ["white", "pink", "babble"])
def test_noise_is_added_at_the_asked_snr(snr, kind):
    x = _speechlike()
    y = A.add_noise(x, snr, np.random.default_rng(1), kind)
    assert y.shape == x.shape and y.dtype == np.float32
    measured = 20 * np.log10(_rms(x) / _rms(y - x))
    assert abs(measured - snr) < 0.5


def test_band_limit_removes_energy_outside_the_band():
    t = np.arange(16000) / 16000
    x = (np.sin(2 * np.pi * 150 * t) + np.sin(2 * np.pi * 1000 * t) + np.sin(2 * np.pi * 6000 * t)).astype(np.float32)
    y = A.band_limit(x, 300.0, 3400.0)
    spec = np.abs(np.fft.rfft(y))
    assert spec[1000] > 100 * max(spec[150], spec[6000])


def test_mu_law_codec_round_trip_is_close_but_lossy():
    x = _speechlike()
    y = A.mu_law(x)
    err = _rms(y - x) / _rms(x)
    assert 0.0 < err < 0.1


def test_reverb_keeps_length_and_level_and_smears_in_time():
    x = np.zeros(16000, np.float32)
    x[4000] = 1.0
    y = A.reverberate(x, 0.5, np.random.default_rng(0))
    assert y.shape == x.shape
    assert np.isclose(_rms(y), _rms(x), rtol=1e-3)
    assert np.abs(y[4500:8000]).max() > 0.01 and np.abs(y[:3990]).max() < 1e-6  # causal tail, nothing before


def test_variants_are_clean_first_seeded_by_clip_and_length_preserving():
    x = _speechlike()
    cfg = A.AugmentConfig(variants=4)
    a = A.augment_variants(x, cfg, "clip-a")
    b = A.augment_variants(x, cfg, "clip-a")
    c = A.augment_variants(x, cfg, "clip-b")
    assert len(a) == 4 and np.array_equal(a[0], x)
    assert all(v.shape == x.shape and np.isfinite(v).all() and np.abs(v).max() <= 1.0 for v in a)
    assert all(np.array_equal(u, v) for u, v in zip(a, b))
    assert any(not np.allclose(u, v) for u, v in zip(a[1:], c[1:]))
    assert A.augment_variants(x, A.AugmentConfig(variants=1), "k")[0] is not None


def test_silence_is_left_alone():
    y, done = A.augment(np.zeros(8000, np.float32), A.AugmentConfig(), np.random.default_rng(0))
    assert done == {} and not y.any()
