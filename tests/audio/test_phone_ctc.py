"""``phonectc``: the packaged phoneme recogniser's log-probabilities as a featurizer (frame convention,
silence, chunking, what the phones say on real speech)."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.decode import load_audio, normalise_loudness
from psfa.audio.features import get_featurizer
from psfa.audio.frames import num_feature_frames
from psfa.audio.phone_ctc import DIM, PhoneCtc, recogniser_log_probs

pytest.importorskip("hama")


@pytest.fixture(scope="module")
def speech(shared_data) -> np.ndarray:
    """9.7 s of read English (LJ Speech 'Printing, in the only sense with which we are at present concerned...')."""
    return load_audio(shared_data / "audio" / "a_en_ljspeech_LJ001-0001.wav")


def test_phonectc_follows_the_frame_convention_and_range():
    feat = get_featurizer("phonectc")
    assert feat.dim == DIM == 191
    for n in (16000, 16000 + 100, 47999, 16000 * 12 + 7):  # one chunk, and several
        out = feat(np.zeros(n, np.float32))
        assert out.shape == (num_feature_frames(n), DIM) and out.dtype == np.float32
        assert out.min() >= -1.0 and out.max() <= 1.0
    # silence is the CTC blank (the last token), and silence inside a clip reads as the silence vector
    assert feat.silence.shape == (DIM,) and int(feat.silence.argmax()) == DIM - 1 and feat.silence[-1] > 0.95
    quiet = feat(np.zeros(32000, np.float32))
    assert (quiet.argmax(1) == DIM - 1).all() and np.abs(quiet - feat.silence[None]).mean() < 0.05


def test_phonectc_hears_the_phones_of_real_speech(speech):
    """On speech the blank gives way to phones; the bilabials of 'printing', 'present', 'from most',
    'represented', 'exhibition' are heard, and silence before the speech
    stays blank."""
    import hama.asr as asr

    feat = get_featurizer("phonectc")
    out = feat(speech)
    tokens = list(asr.ASRModel().decoder_tokens)
    winners = [tokens[i] for i in out.argmax(1)]
    assert 0.15 < np.mean([w != "<blank>" for w in winners]) < 0.7
    for phone in ("p", "m", "b"):  # somewhere 50x (e^4) as likely as in silence
        k = tokens.index(phone)
        assert out[:, k].max() > feat.silence[k] + 0.5, phone
    assert winners.count("p") >= 2 and winners.count("m") >= 2
    assert sum(w == "<blank>" for w in winners[:5]) == 5


def test_chunked_features_match_one_whole_run(speech):
    """Chunks of 5 s with 1 s of context either side read like one run over the whole clip (the recogniser's
    own limit is 30 s): the same winning token on nearly every frame, the values within a few hundredths."""
    whole = recogniser_log_probs(normalise_loudness(speech, -23.0))
    expect = 1.0 + 2.0 * np.maximum(0.5 * (whole[:-1] + whole[1:]), -16.0) / 16.0
    got = PhoneCtc()(speech)
    n = min(len(expect), len(got))
    assert n >= num_feature_frames(speech.size) - 1
    assert (got[:n].argmax(1) == expect[:n].argmax(1)).mean() > 0.9
    assert np.abs(got[:n] - expect[:n]).mean() < 0.05
    # the threads only change the schedule, not the numbers
    assert np.array_equal(PhoneCtc(threads=1)(speech), got)


def test_phonectc_is_level_independent_and_refuses_an_impossible_chunk(speech):
    feat = get_featurizer("phonectc")
    assert np.abs(feat(0.1 * speech) - feat(speech)).max() < 1e-3  # loudness is normalised first
    with pytest.raises(Exception, match="30"):
        PhoneCtc(chunk_s=29.0, context_s=1.0)


def test_without_the_wheel_the_error_says_what_to_install(monkeypatch):
    from psfa.audio import phone_ctc
    from psfa.errors import UserError

    phone_ctc._session.cache_clear()
    for name in ("hama", "hama.asr"):  # as if the wheel were not installed
        monkeypatch.setitem(__import__("sys").modules, name, None)
    try:
        with pytest.raises(UserError, match=r"pip install hama==1\.7\.0") as err:
            get_featurizer("phonectc")
        assert err.value.code == "missing-dependency"
    finally:
        phone_ctc._session.cache_clear()
