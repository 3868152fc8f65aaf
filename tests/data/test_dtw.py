from __future__ import annotations

import numpy as np
from scipy.signal import resample_poly

from psfa.audio.decode import resample_audio
from psfa.audio.espeak import Voice, synth_many
from psfa.audio.features import LogMel
from psfa.data.dtw import dtw_path, video_time_map, warp

TEXT = "Please bring a map, a pen and some paper before five."


def test_dtw_path_is_optimal_on_a_tiny_case() -> None:
    a = np.array([[0.0], [1.0], [2.0], [3.0]])
    b = np.array([[0.0], [0.0], [1.0], [2.0], [2.0], [3.0]])
    path = dtw_path(a, b)
    assert path[0].tolist() == [0, 0] and path[-1].tolist() == [3, 5]
    assert np.all(np.diff(path, axis=0) >= 0)
    assert path.tolist() == [[0, 0], [0, 1], [1, 2], [2, 3], [2, 4], [3, 5]]


def test_dtw_recovers_a_known_time_stretch() -> None:
    (u,) = synth_many([(TEXT, Voice("en-us+m3", rate=160))])
    audio = resample_audio(u.audio, u.sample_rate)
    stretched = resample_poly(audio, 6, 5).astype(np.float32)  # 1.2x slower (and lower pitch)
    f = LogMel()
    ta, tb = audio.size // 640, stretched.size // 640
    a_to_b, b_to_a = video_time_map(f(audio), f(stretched), ta, tb)
    truth = np.clip(np.arange(ta) * 1.2, 0, tb - 1)
    assert np.abs(a_to_b - truth).mean() < 1.0  # within one video frame on average
    assert np.abs(b_to_a - np.clip(np.arange(tb) / 1.2, 0, ta - 1)).mean() < 1.0


def test_dtw_across_voices_and_rates_follows_the_words() -> None:
    slow, fast = synth_many([(TEXT, Voice("en-us+m3", rate=140, pitch=35)),
                             (TEXT, Voice("en-us+f2", rate=190, pitch=70))])
    f = LogMel()
    a, b = resample_audio(slow.audio, slow.sample_rate), resample_audio(fast.audio, fast.sample_rate)
    ta, tb = a.size // 640, b.size // 640
    a_to_b, _ = video_time_map(f(a), f(b), ta, tb)
    wa = np.array([t for _, t in slow.words]) * 25
    wb = np.array([t for _, t in fast.words]) * 25
    assert len(wa) == len(wb)
    err = np.abs(np.interp(wa, np.arange(ta), a_to_b) - wb)
    assert np.median(err) < 1.0, err


def test_warp_interpolates() -> None:
    m = np.arange(5, dtype=np.float32)[:, None]
    assert np.allclose(warp(m, [0.5, 2.25, 9.0])[:, 0], [0.5, 2.25, 4.0])
