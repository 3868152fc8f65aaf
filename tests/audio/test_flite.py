"""Flite speech (psfa.audio.flite): real audio from the flite program, with phone timings that match it."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.audio import flite
from psfa.audio.flite import FliteVoice, parse_segments, phonemes_from_segments
from psfa.data.visemes import classify, is_bilabial
from psfa.errors import UserError

TEXT = "Bob put a blue map by the pump, maybe before noon."


def _frame_db(audio: np.ndarray, rate: int, a: float, b: float) -> float:
    seg = audio[int(a * rate): max(int(b * rate), int(a * rate) + 1)]
    return float(10 * np.log10(np.mean(np.square(seg, dtype=np.float64)) + 1e-12))


def _pitch_hz(audio: np.ndarray, rate: int) -> float:
    """Median autocorrelation pitch of the loud 64 ms frames."""
    hop, size, f0 = 512, 1024, []
    loud = np.abs(audio).max() * 0.2
    for i in range(0, audio.size - size, hop):
        s = audio[i:i + size].astype(np.float64)
        if np.abs(s).max() < loud:
            continue
        s = s - s.mean()
        ac = np.correlate(s, s, "full")[size - 1:]
        lo, hi = rate // 400, rate // 60
        f0.append(rate / (lo + int(np.argmax(ac[lo:hi]))))
    return float(np.median(f0))


def test_parse_segments_reads_names_and_end_times() -> None:
    segs = parse_segments("pau:0.195 p:0.280 l:0.316 iy:0.491 junk h#:x \n")
    assert segs == [("pau", 0.195), ("p", 0.28), ("l", 0.316), ("iy", 0.491)]
    ph = phonemes_from_segments(segs, duration=0.4)
    assert [p.name for p in ph] == ["_", "p", "l", "i:"]
    assert ph[-1].end == pytest.approx(0.4) and ph[0].start == 0.0
    assert all(a.end == b.start for a, b in zip(ph, ph[1:]))


def test_every_flite_phone_has_a_viseme_class() -> None:
    for arpabet, espeak_name in flite.TO_ESPEAK.items():
        classes = classify(espeak_name)
        assert classes and all(c for c in classes), arpabet
    assert is_bilabial(flite.TO_ESPEAK["m"]) and not is_bilabial(flite.TO_ESPEAK["n"])


@pytest.mark.parametrize("name", flite.VOICES)
def test_voice_speaks_with_timings_that_match_its_audio(name: str) -> None:
    utt = flite.synth(TEXT, FliteVoice(name=name))
    assert utt.sample_rate == 16000 and utt.seconds > 2.0
    ph = utt.phonemes
    assert ph[0].start == 0.0 and ph[-1].end == pytest.approx(utt.seconds, abs=0.02)
    assert all(a.end == pytest.approx(b.start) for a, b in zip(ph, ph[1:]))
    # the phones are those of the text: 10 /p b m/ (Bob x2, put, blue, map, by, pump x2, maybe)
    assert sum(is_bilabial(p.name) for p in ph) >= 9
    # and they sit where the audio says: the pauses are quieter than the vowels
    vowels = [p for p in ph if classify(p.name)[0] in ("open", "mid", "front", "back_round", "close_round")]
    pauses = [p for p in ph if p.name == "_" and p.end - p.start > 0.05]
    assert pauses and vowels
    vowel_db = np.median([_frame_db(utt.audio, utt.sample_rate, p.start, p.end) for p in vowels])
    pause_db = max(_frame_db(utt.audio, utt.sample_rate, p.start + 0.02, p.end - 0.02) for p in pauses)
    assert vowel_db - pause_db > 20.0, (vowel_db, pause_db)


def test_same_text_and_voice_give_the_same_audio_and_settings_change_it() -> None:
    v = FliteVoice("rms", stretch=1.0)
    a, b = flite.synth_many([("Maybe by the pump.", v), ("Maybe by the pump.", v)], workers=2)
    assert np.array_equal(a.audio, b.audio) and a.phonemes == b.phonemes
    slow = flite.synth("Maybe by the pump.", FliteVoice("rms", stretch=1.3))
    assert slow.seconds > 1.2 * a.seconds
    base = flite.synth(TEXT, FliteVoice("slt"))
    high = flite.synth(TEXT, FliteVoice("slt", f0_mean=260))
    assert _pitch_hz(high.audio, high.sample_rate) > 1.2 * _pitch_hz(base.audio, base.sample_rate)


def test_unknown_voice_and_missing_program_are_clear_errors(monkeypatch) -> None:
    with pytest.raises(ValueError, match="unknown flite voice"):
        flite.synth("hello", FliteVoice("nobody"))
    monkeypatch.setenv("PATH", "/nonexistent")  # as on a machine without the flite package
    with pytest.raises(UserError, match="flite is not installed"):
        flite.synth("hello")
