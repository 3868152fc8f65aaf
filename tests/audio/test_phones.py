from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.decode import resample_audio
from psfa.audio.espeak import Voice, synth_many
from psfa.audio.features import get_featurizer
from psfa.audio.phones import PHONES, espeak_pronunciation, phones_to_frames

TEXTS = ("Peter picked a bumpy path by the bay.", "The zorbulax moved past Biscuit.")


@pytest.fixture(scope="module")
def speech():
    utts = synth_many([(TEXTS[0], Voice("en-us+m3")), (TEXTS[1], Voice("en-us+f2", rate=180, pitch=65))])
    return [(t, u, resample_audio(u.audio, u.sample_rate)) for t, u in zip(TEXTS, utts)]


@pytest.fixture(scope="module")
def phones():
    return get_featurizer("phones")


def test_forced_alignment_finds_p_near_espeak_timing(speech, phones) -> None:
    for text, utt, audio in speech:
        ours = [s for n, s, _ in phones.align(audio, text) if n == "P"]
        truth = [p.start for p in utt.phonemes if p.name == "p"]
        assert ours and len(ours) == len(truth), (ours, truth)
        assert np.max(np.abs(np.array(ours) - np.array(truth))) < 0.03, (ours, truth)


def test_phone_features(speech, phones) -> None:
    text, utt, audio = speech[1]
    x = phones(audio, text)
    assert x.shape == (-(-audio.size // 320), 40) and phones.dim == 40
    assert np.allclose(x.sum(1), 1.0)
    labels = [PHONES[i] for i in x.argmax(1)]
    assert labels[0] == "SIL" or labels[0] == "DH"
    assert {"Z", "B", "P", "S", "K", "T"} <= set(labels)  # zorbulax (not in the dictionary) aligned too
    assert np.array_equal(phones.silence, phones_to_frames([], 1)[0])


def test_phone_features_without_transcript(speech, phones) -> None:
    _, _, audio = speech[0]
    x = phones(audio)
    labels = {PHONES[i] for i in x.argmax(1)}
    assert len(labels) > 8 and "SIL" in labels


def test_helpers() -> None:
    assert espeak_pronunciation("zorbulax").split()[0] == "Z"
    frames = phones_to_frames([("P", 0.0, 0.05), ("AA", 0.05, 0.2)], 12)
    labels = [PHONES[i] for i in frames.argmax(1)]
    assert labels[:3] == ["P", "P", "AA"] and labels[9:] == ["AA", "SIL", "SIL"]
    joint = get_featurizer("logmel+phones")
    assert joint.name == "logmel+phones" and joint.dim == 80 and joint.silence[40 + PHONES.index("SIL")] == 1.0


@pytest.mark.shared_data
def test_alignment_on_real_speech(shared_data, phones) -> None:
    from psfa.audio.decode import load_audio

    audio = load_audio(shared_data / "audio" / "a_en_jfk.flac")
    text = "And so my fellow Americans, ask not what your country can do for you, ask what you can do for your country."
    aligned = phones.align(audio, text)
    speech = [(n, a, b) for n, a, b in aligned if n != "SIL"]
    assert [n for n, _, _ in speech[:11]] == "AE N D S OW M AY F EH L OW".split()  # and so my fellow
    starts = np.array([a for _, a, _ in aligned])
    assert np.all(np.diff(starts) > 0) and aligned[-1][2] <= audio.size / 16000 + 0.02
    # the aligner's pauses are quiet and its phones are not: it follows the audio
    rms = lambda a, b: float(np.sqrt(np.mean(audio[int(a * 16000):int(b * 16000)] ** 2)))  # noqa: E731
    pauses = [rms(a, b) for n, a, b in aligned[1:-1] if n == "SIL" and b - a > 0.1]
    vowels = [rms(a, b) for n, a, b in speech if n in ("AE", "OW", "AY", "UW", "AA", "AO")]
    assert pauses and np.median(pauses) < 0.3 * np.median(vowels)
    x = phones(audio, text)
    assert x.shape == (550, 40) and x[:, PHONES.index("SIL")].mean() < 0.5
