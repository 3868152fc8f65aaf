"""Audio augmentation for training: the recording conditions users' speech arrives in.

Each augmentation keeps the length and the timing of the audio (so the motion stays aligned):
additive noise at an SNR (white, pink or babble from a mixture of time-shifted copies), reverberation
(an exponentially decaying noise impulse response with an RT60), band limits (telephone 300-3400 Hz,
or a low-pass), an 8-bit mu-law codec round trip, and gain. Speed and pitch perturbation would change
the timing or need a time-stretcher and are not here; the synthetic corpus varies pitch, range and
rate through its espeak-ng voices instead.

:func:`augment_variants` makes ``K`` seeded variants of a clip (variant 0 is the clean audio); the
training sampler draws one per window, and the feature cache stores each variant's features once.
"""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass

import numpy as np

from psfa.audio.decode import SAMPLE_RATE

_EPS = 1e-12


@dataclass(frozen=True)
class AugmentConfig:
    """How many variants and the ranges each augmentation draws from."""

    variants: int = 4
    """Feature variants per clip, the clean one included (1 = no augmentation)."""
    snr_db: tuple[float, ...] = (0.0, 5.0, 10.0, 20.0, 30.0)
    noise_prob: float = 0.8
    reverb_prob: float = 0.5
    rt60_s: tuple[float, float] = (0.2, 0.8)
    band_prob: float = 0.35
    codec_prob: float = 0.2
    gain_db: tuple[float, float] = (-20.0, 6.0)
    seed: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)) + _EPS))


def _coloured_noise(n: int, kind: str, rng: np.random.Generator) -> np.ndarray:
    white = rng.standard_normal(n)
    if kind == "white":
        return white
    spec = np.fft.rfft(white)
    f = np.fft.rfftfreq(n, 1.0 / SAMPLE_RATE)
    spec /= np.sqrt(np.maximum(f, 20.0))  # 1/f power
    return np.fft.irfft(spec, n)


def _babble(audio: np.ndarray, rng: np.random.Generator, talkers: int = 5) -> np.ndarray:
    """Several circularly shifted, sign-flipped copies of the clip: speech-shaped noise without words."""
    n = audio.size
    out = np.zeros(n, np.float64)
    for _ in range(talkers):
        out += np.roll(audio, int(rng.integers(n // 5, max(n // 5 + 1, 4 * n // 5)))) * rng.choice([-1.0, 1.0])
    return out


def add_noise(audio: np.ndarray, snr_db: float, rng: np.random.Generator, kind: str = "white") -> np.ndarray:
    """``audio`` plus ``kind`` noise (white, pink, babble) at ``snr_db`` below its RMS."""
    noise = _babble(audio, rng) if kind == "babble" else _coloured_noise(audio.size, kind, rng)
    noise *= _rms(audio) / _rms(noise) * 10.0 ** (-snr_db / 20.0)
    return (audio + noise).astype(np.float32)


def reverberate(audio: np.ndarray, rt60_s: float, rng: np.random.Generator) -> np.ndarray:
    """Convolve with an exponentially decaying noise impulse response (60 dB decay in ``rt60_s``)."""
    n = int(rt60_s * SAMPLE_RATE)
    t = np.arange(n) / SAMPLE_RATE
    ir = rng.standard_normal(n) * np.exp(-6.9 * t / rt60_s)
    ir[0] = 1.0  # the direct path
    ir /= np.sqrt(np.sum(ir ** 2))
    size = 1 << int(np.ceil(np.log2(audio.size + n)))
    wet = np.fft.irfft(np.fft.rfft(audio, size) * np.fft.rfft(ir, size), size)[: audio.size]
    return (wet * _rms(audio) / _rms(wet)).astype(np.float32)


def band_limit(audio: np.ndarray, low_hz: float, high_hz: float) -> np.ndarray:
    """Zero the spectrum outside ``[low_hz, high_hz]`` (brick-wall, whole clip)."""
    spec = np.fft.rfft(audio)
    f = np.fft.rfftfreq(audio.size, 1.0 / SAMPLE_RATE)
    spec[(f < low_hz) | (f > high_hz)] = 0.0
    return np.fft.irfft(spec, audio.size).astype(np.float32)


def mu_law(audio: np.ndarray, bits: int = 8) -> np.ndarray:
    """Round trip through ``bits``-bit mu-law (the G.711 telephone codec's quantiser)."""
    mu = float(2 ** bits - 1)
    peak = max(float(np.abs(audio).max()), _EPS)
    x = np.clip(audio / peak, -1.0, 1.0)
    y = np.sign(x) * np.log1p(mu * np.abs(x)) / np.log1p(mu)
    q = np.round((y + 1.0) / 2.0 * mu) / mu * 2.0 - 1.0
    return (np.sign(q) * np.expm1(np.abs(q) * np.log1p(mu)) / mu * peak).astype(np.float32)


def augment(audio: np.ndarray, config: AugmentConfig, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """One random degradation of ``audio (S,)``; returns it and what was applied."""
    x = np.asarray(audio, np.float32).reshape(-1).copy()
    if x.size == 0 or _rms(x) < 1e-5:
        return x, {}
    done: dict = {}
    if rng.random() < config.reverb_prob:
        done["rt60_s"] = float(rng.uniform(*config.rt60_s))
        x = reverberate(x, done["rt60_s"], rng)
    if rng.random() < config.noise_prob:
        done["noise"] = str(rng.choice(["white", "pink", "babble"]))
        done["snr_db"] = float(rng.choice(config.snr_db))
        x = add_noise(x, done["snr_db"], rng, done["noise"])
    if rng.random() < config.band_prob:
        done["band_hz"] = [300.0, 3400.0] if rng.random() < 0.5 else [0.0, float(rng.uniform(2500.0, 5000.0))]
        x = band_limit(x, *done["band_hz"])
    if rng.random() < config.codec_prob:
        done["codec"] = "mu-law-8"
        x = mu_law(x)
    done["gain_db"] = float(rng.uniform(*config.gain_db))
    x = x * np.float32(10.0 ** (done["gain_db"] / 20.0))
    peak = float(np.abs(x).max())
    if peak > 1.0:
        x /= peak
    return x.astype(np.float32), done


def augment_variants(audio: np.ndarray, config: AugmentConfig, key: str) -> list[np.ndarray]:
    """``config.variants`` versions of one clip's audio, seeded by ``key`` (clip id): clean first."""
    rng = np.random.default_rng([config.seed, int(hashlib.sha256(key.encode()).hexdigest()[:15], 16)])
    return [np.asarray(audio, np.float32)] + [augment(audio, config, rng)[0] for _ in range(config.variants - 1)]
