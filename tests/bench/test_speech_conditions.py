"""Real noise and other languages scored without tracking (psfa.bench.speech_conditions), on the real
clips of the shared audio folder through the real decoder, with a predictor that opens the lower lip by
the audio's loudness, so every figure has a known answer."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.bench import speech_conditions as SC
from psfa.topology import get_topology

TOPO = get_topology("mediapipe468")
LOWER_LIP = 14  # an inner lower-lip vertex of the mediapipe topology


def _loudness_predictor(gain: float = 1.0):
    """Audio -> displacements: the lower lip moves down by the RMS of each 40 ms frame (mm)."""

    def predict(audio: np.ndarray, frames: int) -> np.ndarray:
        hop = 640
        rms = np.array([np.sqrt(np.mean(audio[i * hop:(i + 1) * hop] ** 2) + 1e-12) for i in range(frames)])
        out = np.zeros((frames, TOPO.num_vertices, 3), np.float32)
        out[:, LOWER_LIP, 1] = -gain * 60.0 * rms
        return out

    return predict


@pytest.mark.shared_data
def test_noise_set_scores_against_the_clean_sentence(shared_data):
    clips = SC.load_clips(shared_data / "audio")
    assert clips is not None and set(clips.noisy) == set(SC.NOISY) and len(clips.clean) > 6 * 16000
    scores = SC.score_noise(_loudness_predictor(), clips, TOPO.template, TOPO)
    assert set(scores) == set(SC.NOISY)
    # louder noise moves a loudness-driven mouth further from its clean animation
    drift = [scores[k]["drift"] for k in ("meeting 20 dB", "meeting 10 dB", "meeting 0 dB")]
    assert drift[0] < drift[1] < drift[2]
    assert scores["meeting 20 dB"]["gap_corr"] > scores["meeting 0 dB"]["gap_corr"]
    # the clean sentence as its own "noisy" version changes nothing
    same = SC.ConditionClips(clips.clean, {"none": clips.clean}, {})
    none = SC.score_noise(_loudness_predictor(), same, TOPO.template, TOPO)["none"]
    assert none["drift"] == 0 and none["gap_corr"] == pytest.approx(1.0) and none["amp"] == pytest.approx(1.0)


@pytest.mark.shared_data
def test_language_clips_compare_the_mouth_with_the_persons_tracking(shared_data):
    clips = SC.load_clips(shared_data / "audio")
    assert clips is not None and set(clips.languages) == set(SC.LANGUAGES)
    full = SC.score_languages(_loudness_predictor(1.0), clips, TOPO.template, TOPO,
                              [np.array([0.0, 2.0, 4.0, 0.5])], threshold_mm=1.0)
    half = SC.score_languages(_loudness_predictor(0.5), clips, TOPO.template, TOPO,
                              [np.array([0.0, 2.0, 4.0, 0.5])], threshold_mm=1.0)
    for label in SC.LANGUAGES:
        assert full[label]["amp_vs_tracked"] > 0
        assert half[label]["amp_vs_tracked"] == pytest.approx(0.5 * full[label]["amp_vs_tracked"], rel=1e-4)
        assert full[label]["tracked_closed_share"] == 0.5 and 0 <= full[label]["closed_share"] <= 1


def test_a_missing_clip_leaves_the_section_out(tmp_path):
    assert SC.load_clips(tmp_path) is None
    assert SC.CLEAN in SC.missing(tmp_path) and len(SC.missing(tmp_path)) == 1 + len(SC.NOISY) + len(SC.LANGUAGES) - 1
