"""Forced alignment finds the /p b m/ of a generated sentence near the generator's own timings."""

from __future__ import annotations

import pytest

pytest.importorskip("pocketsphinx")


def test_alignment_finds_bilabials(tmp_path):
    from psfa.audio.alignment import align_phones, bilabial_segments
    from psfa.data.synth import Subject, render_sentence

    r = render_sentence("Bring me the blue paper from the big brown box.", Subject(id="S01"), seed=0)
    found = bilabial_segments(align_phones(r.audio, r.text))
    truth = [(p, a) for p, a, _ in r.phonemes if p in ("p", "b", "m")]
    assert len(found) >= len(truth) - 2
    # every aligned bilabial lies within 80 ms of one of the generator's bilabials
    for seg in found:
        assert min(abs(seg.start - a) for _, a in truth) < 0.08
    assert seg.frames(25.0)[1] > seg.frames(25.0)[0]
