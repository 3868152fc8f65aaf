"""Tracking real talking-head clips from ../shared/data (skipped when absent)."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.topology import get_topology
from psfa.tracking import Recording
from psfa.tracking.quality import _lagged_corr, frame_rms, lip_speech_sync

pytestmark = [pytest.mark.shared_data, pytest.mark.slow]

#: Lip activity vs speech envelope (see psfa.tracking.quality.lip_speech_sync). Measured: 0.43 on
#: v_tedlieu_01 (0.39 / 0.47 on its two halves); the same statistic with the audio circularly
#: shifted (no true relation) has a 99th percentile of 0.15. 0.3 separates the two with margin.
MIN_LIP_SPEECH_CORRELATION = 0.3


def test_ted_tracked_fraction_and_shapes(ted_recording: Recording) -> None:
    rec = ted_recording
    q = rec.quality
    assert q["tracked_fraction"] >= 0.95
    assert abs(q["duration_s"] - 59.96) < 0.1
    assert rec.displacements.shape == (1499, 468, 3) and rec.displacements.dtype == np.float32
    assert rec.identity.shape == (468, 3) and rec.head_pose.shape == (1499, 4, 4)
    assert rec.audio.shape == (round(1499 / 25 * 16000),)
    assert (rec.confidence > 0.5).mean() > 0.95
    # metric scale: the identity's eyes sit about 63 mm apart (iris convention), a face ~13-16 cm wide
    topo = get_topology()
    width = rec.identity[topo.landmarks["left_cheek"], 0] - rec.identity[topo.landmarks["right_cheek"], 0]
    assert 120 < width < 170
    # stable vertices barely move after alignment; lips move a lot
    assert q["jitter_stable_mm"]["smoothed"] < 0.1
    stable_motion = np.abs(rec.displacements[:, topo.regions["stable"]]).mean()
    lip_motion = np.abs(rec.displacements[:, topo.regions["lips_inner"], 1]).mean()
    assert lip_motion > 4 * stable_motion


def test_ted_lip_gap_follows_speech(ted_recording: Recording) -> None:
    topo = get_topology()
    gap = topo.lip_gap(ted_recording.vertices())
    assert 0.0 < np.percentile(gap, 50) < 15.0
    assert np.percentile(gap, 5) < 1.5  # the lips close
    assert np.percentile(gap, 95) > 6.0  # and open
    sync = lip_speech_sync(gap, ted_recording.audio)
    assert sync["correlation"] > MIN_LIP_SPEECH_CORRELATION
    assert -8 <= sync["lag_frames"] <= 2  # lips lead or are in time with the sound
    shifted = lip_speech_sync(gap, np.roll(ted_recording.audio, 16000 * 17))
    assert shifted["correlation"] < sync["correlation"] - 0.15


def test_same_speech_two_crops(aoc_pair) -> None:
    topo = get_topology()
    a, b = aoc_pair
    env_a = frame_rms(a.audio, a.num_frames)
    env_b = frame_rms(b.audio, b.num_frames)
    lag = max(range(-25, 26), key=lambda k: _lagged_corr(env_a, env_b, k))
    assert _lagged_corr(env_a, env_b, lag) > 0.8
    ga, gb = topo.lip_gap(a.vertices()), topo.lip_gap(b.vertices())
    assert _lagged_corr(ga, gb, lag) > 0.6  # measured 0.74 at the audio lag
    n = min(len(ga), len(gb)) - abs(lag)
    x, y = (ga[lag:][:n], gb[:n]) if lag >= 0 else (ga[:n], gb[-lag:][:n])
    assert np.median(np.abs(x - y)) < 3.0  # mm: both crops give the same metric scale (measured 1.9)


def test_save_load_and_clips(ted_recording: Recording, tmp_path) -> None:
    rec = ted_recording
    rec.save(tmp_path / "rec")
    back = Recording.load(tmp_path / "rec")
    np.testing.assert_array_equal(back.displacements, rec.displacements)
    np.testing.assert_array_equal(back.audio, rec.audio)
    assert back.quality == rec.quality and back.topology == "mediapipe468"
    clips = back.to_clips("tedlieu", max_seconds=8.0)
    assert len(clips) >= 6
    assert all(1.2 <= c.seconds <= 8.0 + 1e-6 for c in clips)
    assert sum(c.seconds for c in clips) > 0.6 * rec.seconds
    assert len({c.sentence for c in clips}) == len(clips)
    assert clips[0].sentence.startswith("v_tedlieu_01-")
    c = clips[1]
    a = round(c.meta["start_s"] * 25)
    np.testing.assert_array_equal(c.displacements, rec.displacements[a : a + c.num_frames])
    assert abs(len(c.audio) / 16000 - c.seconds) < 0.05
