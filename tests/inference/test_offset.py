"""Audio/video offset: estimated from tracked vs audio-predicted lip gaps, trusted only when clear."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.inference.offset import OffsetConfig, estimate_from_gaps, shift_audio


def _gap(frames: int = 750, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(frames + 20)
    k = np.hanning(7)
    return np.convolve(x, k / k.sum(), mode="same")[10:-10]  # syllable-like, about 4 Hz


@pytest.mark.parametrize("shift_frames", [-5, -2, 0, 3, 5])
def test_a_delay_of_the_predicted_gap_is_found(shift_frames):
    tracked = _gap()
    rng = np.random.default_rng(1)
    predicted = np.roll(tracked, shift_frames) + 0.8 * tracked.std() * rng.standard_normal(tracked.size)
    est = estimate_from_gaps(tracked, predicted)
    assert est.trusted, est.reason
    assert abs(est.delay_ms - 40.0 * shift_frames) < 20.0


def test_an_unrelated_prediction_is_not_trusted():
    est = estimate_from_gaps(_gap(seed=0), _gap(seed=1))
    assert not est.trusted and "below" in est.reason


def test_a_peak_at_the_edge_of_the_range_is_not_trusted():
    tracked = _gap()
    est = estimate_from_gaps(tracked, np.roll(tracked, 8), config=OffsetConfig(max_lag=6))
    assert not est.trusted and "edge" in est.reason


def test_shift_audio_advances_the_sound_and_the_words():
    from psfa.tracking.recording import Recording

    audio = np.zeros(16000, np.float32)
    audio[8000] = 1.0
    rec = Recording(audio=audio, displacements=np.zeros((25, 468, 3), np.float32), identity=np.zeros((468, 3), np.float32),
                    head_pose=np.zeros((25, 4, 4), np.float32), confidence=np.ones(25, np.float32), transcript="hi",
                    quality={}, topology="mediapipe468", source="t", words=[("hi", 0.5, 0.7)])
    late = shift_audio(rec, 100.0)  # the sound came 100 ms late: bring it forward
    assert int(np.argmax(late.audio)) == 8000 - 1600 and late.audio.size == audio.size
    assert late.words[0][1] == pytest.approx(0.4)
    assert int(np.argmax(shift_audio(rec, -100.0).audio)) == 8000 + 1600


@pytest.fixture(scope="module")
def ted(shared_data):
    """v_tedlieu_01 tracked whole (60 s): a synced real clip."""
    from psfa.tracking import track

    return track(shared_data / "videos" / "v_tedlieu_01.mp4")


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("delay_ms", [-200.0, -120.0, 0.0, 80.0, 200.0])
def test_the_shipped_base_recovers_a_shifted_soundtrack(ted, delay_ms, settings_env):
    """Copies of a real clip with the audio moved by -200..+200 ms: the enroll job's estimate finds it."""
    from psfa.inference.offset import correct_offset, estimate_offset
    from psfa.pipeline import default_base_model
    from psfa.training.checkpoint import load_checkpoint

    ck = load_checkpoint(default_base_model())
    synced = estimate_offset(ted, ck)
    shifted = shift_audio(ted, -delay_ms)  # delay the sound by delay_ms
    est = estimate_offset(shifted, ck)
    assert est.trusted, est.reason
    assert abs((est.delay_ms - synced.delay_ms) - delay_ms) <= 40.0
    fixed, applied = correct_offset(shifted, ck)
    assert applied.applied == (abs(applied.delay_ms) >= 20.0)
    assert abs(estimate_offset(fixed, ck).delay_ms) <= 40.0
