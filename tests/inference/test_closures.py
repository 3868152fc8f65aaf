"""Transcript-guided closures: the fitted closure shape, closing on the aligned /p b m/ only, and the
transcript through ``animate`` (a tiny enrolled model and a synthetic sentence with known bilabials)."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.inference.closures import ClosureShape, apply_closures, closure_weights, displacement_gap
from psfa.topology import get_topology

TOPO = get_topology("mediapipe468")
CENTRE = TOPO.centre_lip_pairs


def _talking(frames: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Displacements that open along one jaw-and-lip field ``F`` by a gap-like signal, plus noise."""
    rng = np.random.default_rng(seed)
    field = rng.normal(0, 0.3, (TOPO.num_vertices, 3)).astype(np.float32)
    field[CENTRE[:, 0], 1] += 0.5
    field[CENTRE[:, 1], 1] -= 0.5
    field /= displacement_gap(field, CENTRE)  # 1 mm of gap per unit
    opening = np.clip(np.sin(np.arange(frames) / 3.0) * 6 + 4, 0, None)  # mm, closed about a quarter of frames
    disp = opening[:, None, None] * field[None] + rng.normal(0, 0.01, (frames, TOPO.num_vertices, 3))
    return disp.astype(np.float32), field


def test_fit_recovers_the_opening_field_and_the_closed_gap():
    disp, field = _talking()
    shape = ClosureShape.fit(disp, CENTRE)
    assert displacement_gap(shape.field, CENTRE) == pytest.approx(1.0, abs=1e-4)
    assert np.abs(shape.field - field).max() < 0.02
    assert shape.closed_mm == pytest.approx(0.0, abs=0.05)  # the lowest frames are the closed ones
    back = ClosureShape.from_dict(shape.to_dict())
    assert np.abs(back.field - shape.field).max() <= 5e-5 and back.closed_mm == pytest.approx(shape.closed_mm, abs=1e-4)


def test_fit_refuses_still_lips():
    with pytest.raises(ValueError, match="never move"):
        ClosureShape.fit(np.zeros((50, TOPO.num_vertices, 3), np.float32), CENTRE)
    with pytest.raises(ValueError, match="at least 10 frames"):
        ClosureShape.fit(np.zeros((5, TOPO.num_vertices, 3), np.float32), CENTRE)


def test_weights_cover_the_spans_with_a_ramp_frame_either_side():
    w = closure_weights([(3, 5), (9, 10), (-2, 1), (12, 40)], 14, ramp=0.5)
    assert w.tolist() == [1, 0.5, 0.5, 1, 1, 0.5, 0, 0, 0.5, 1, 0.5, 0.5, 1, 1]
    assert closure_weights([(3, 5)], 7).tolist() == [0, 0, 0.25, 1, 1, 0.25, 0]


def test_apply_closes_the_spans_to_the_closed_gap_and_nothing_else():
    disp, field = _talking()
    shape = ClosureShape(field, 0.2)
    gap = displacement_gap(disp, CENTRE)
    open_frames = np.flatnonzero(gap > 3.0)
    a = int(open_frames[10])
    spans = [(a, a + 2)]
    out = apply_closures(disp, spans, shape, CENTRE)
    new = displacement_gap(out, CENTRE)
    np.testing.assert_allclose(new[a:a + 2], 0.2, atol=1e-3)  # shut on the span
    assert new[a - 1] == pytest.approx(0.2 + 0.75 * (gap[a - 1] - 0.2), abs=1e-3)  # a quarter of the way
    assert new[a + 2] == pytest.approx(0.2 + 0.75 * (gap[a + 2] - 0.2), abs=1e-3)
    untouched = np.ones(len(disp), bool)
    untouched[a - 1:a + 3] = False
    np.testing.assert_array_equal(out[untouched], disp[untouched])
    # a frame already closer than the closed gap is left as it is
    closed = int(np.flatnonzero(gap < 0.1)[5])
    np.testing.assert_array_equal(apply_closures(disp, [(closed, closed + 1)], shape, CENTRE)[closed], disp[closed])


def test_a_transcript_closes_the_lips_on_its_bilabials(tmp_path):
    """Through ``animate``: a tiny enrolled model keeps the enrollment's closure shape; with the sentence's
    text the predicted lip gap on the aligned /p b m/ falls to the person's closed gap, and without it the
    animation is unchanged."""
    pytest.importorskip("pocketsphinx")
    from psfa.audio.alignment import align_phones, bilabial_segments
    from psfa.bench.method import synthetic_recording
    from psfa.data.synth import Subject, render_sentence
    from psfa.pipeline import animate, enroll
    from psfa.training.checkpoint import read_meta

    rec, _ = synthetic_recording(8.0, seed=3)
    res = enroll(rec, tmp_path / "work", preset="tiny", threads=1)
    meta = read_meta(res.checkpoint_dir)
    assert len(meta["closure"]["field"]) == TOPO.num_vertices

    text = "Bring me the blue paper from the big brown box."
    speech = render_sentence(text, Subject(id="S02"), seed=1).audio
    plain = animate(speech, res.checkpoint_dir, res.style_code)
    closed = animate(speech, res.checkpoint_dir, res.style_code, transcript=text)
    assert "closures" not in plain.info
    assert closed.info["closures"]["shape"] == "enrollment" and closed.info["closures"]["segments"] >= 5
    spans = [p.frames(25.0, plain.num_frames) for p in bilabial_segments(align_phones(speech, text))]
    target = meta["closure"]["closed_mm"]
    gap_plain = displacement_gap(plain.displacements, CENTRE)
    gap_closed = displacement_gap(closed.displacements, CENTRE)
    for a, b in spans:
        assert gap_closed[a:b].max() <= max(target, gap_plain[a:b].max()) + 1e-3
        assert gap_closed[a:b].max() <= target + 1e-3 or gap_plain[a:b].max() <= target + 1e-3
    inside = np.zeros(plain.num_frames, bool)
    for a, b in spans:
        inside[max(0, a - 1):b + 1] = True
    np.testing.assert_array_equal(closed.displacements[~inside], plain.displacements[~inside])
    assert closed.info["closures"]["words"] == "transcript"


def test_recognised_words_close_the_lips_of_real_speech(shared_data, tmp_path):
    """Without a transcript, ``recognise`` has pocketsphinx hear the words of a real English recording
    ("Severe myopia contributed to Ruth's inferiority complex": m, b, m-p) and closes on them."""
    pytest.importorskip("pocketsphinx")
    from psfa.audio.decode import load_audio
    from psfa.data.corpus import Corpus
    from psfa.data.synth import make_corpus
    from psfa.pipeline import animate
    from psfa.training.loop import train
    from psfa.training.presets import get_preset

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = train(get_preset("tiny", max_steps=1), [Corpus(corpus.root)], tmp_path / "ck").checkpoint_dir
    from psfa.training.checkpoint import read_meta

    style = next(iter(read_meta(ck)["styles"].values()))
    speech = load_audio(shared_data / "audio" / "a_en_voca_test_sentence.wav")
    heard = animate(speech, ck, style, recognise=True)
    assert heard.info["closures"]["words"] == "recognised" and heard.info["closures"]["segments"] >= 3
    assert "closures" not in animate(speech, ck, style).info
