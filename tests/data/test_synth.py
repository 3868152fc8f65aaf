from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.espeak import Voice
from psfa.audio.flite import FliteVoice
from psfa.data.articulation import Style, rig_for
from psfa.data.synth import (
    Subject,
    SynthConfig,
    assign_sentences,
    corpus_subjects,
    make_subjects,
    random_subject,
    render_sentence,
    restyle,
    synthesize_corpus,
)
from psfa.data.visemes import is_bilabial
from psfa.topology import get_topology

TEXT = "Bob put a blue bow on the present, maybe by the pump."


def _styles(n: int = 6) -> list[Style]:
    rng = np.random.default_rng(7)
    return [Style()] + [Style.random(rng) for _ in range(n - 1)]


def _bilabial_frames(phonemes) -> list[int]:
    return [int(round(0.5 * (a + b) * 25)) for n, a, b in phonemes if is_bilabial(n)]


def test_lips_close_on_bilabials_in_every_style() -> None:
    topo = get_topology()
    rig = rig_for(topo.name)
    for k, style in enumerate(_styles()):
        r = render_sentence(TEXT, Subject(f"s{k}", style=style), seed=k)
        frames = _bilabial_frames(r.phonemes)
        assert len(frames) >= 6
        gap = topo.lip_gap(topo.template[None] + r.displacements)
        assert gap[frames].max() < 1.0, (style, gap[frames])
        pairs = rig.pair_gaps(r.displacements.astype(np.float64))  # every inner-lip pair, corner to corner
        assert pairs[frames].max() < 1.0 and pairs.min() > -0.05  # closed, and the lips never overlap
        assert gap.max() > 4.0  # the mouth does open between them
        assert np.isfinite(r.displacements).all()
        assert r.audio.size == 640 * r.displacements.shape[0]


def test_styles_differ_where_they_should() -> None:
    topo = get_topology()
    rig = rig_for(topo.name)
    text = "Who would move the blue pool?"
    small = Subject("a", style=Style(jaw=0.6, protrusion=0.5))
    big = Subject("b", style=Style(jaw=1.4, protrusion=1.6))
    ra, rb = render_sentence(text, small, seed=1), render_sentence(text, big, seed=1)
    assert ra.phonemes == rb.phonemes  # same voice: same timeline, only the style differs
    chin = topo.landmarks["chin"]
    lips = topo.regions["lips"]
    assert rb.displacements[:, chin, 1].min() < 1.8 * ra.displacements[:, chin, 1].min()  # jaw drops further
    prot_a = ra.displacements[:, lips, 2].max()
    prot_b = rb.displacements[:, lips, 2].max()
    assert prot_b > 2.0 * prot_a
    # the stable region (forehead, nose ridge) never moves
    assert np.abs(rb.displacements[:, topo.regions["stable"]]).max() < 1e-4
    # asymmetry: the subject's left side moves more
    left = Subject("c", style=Style(asymmetry=0.3))
    rl = render_sentence(text, left, seed=1)
    x = rig.template[:, 0] - rig.centre[0]
    mag = np.linalg.norm(rl.displacements, axis=2).mean(0)
    assert mag[x > 10].mean() > 1.1 * mag[x < -10].mean()


def test_swap_ground_truth_equals_direct_render(small_corpus) -> None:
    subjects = corpus_subjects(small_corpus)
    clip = small_corpus.load(small_corpus.infos[0].id)
    p = subjects[clip.subject]
    q = next(s for s in subjects.values() if s.id != p.id)
    swapped = restyle(clip, q.style)
    direct = render_sentence(clip.transcript, Subject("x", voice=p.voice, style=q.style), seed=clip.meta["seed"])
    assert np.array_equal(swapped, direct.displacements)
    assert np.array_equal(restyle(clip, p.style), clip.displacements)  # own style reproduces the clip
    assert np.abs(swapped - clip.displacements).max() > 1.0


def test_corpus_is_deterministic_by_seed(tmp_path, small_corpus) -> None:
    again = synthesize_corpus(tmp_path / "again", SynthConfig(subjects=3, sentences=6, seed=0))
    assert [c.id for c in again.infos] == [c.id for c in small_corpus.infos]
    for info in small_corpus.infos[:4]:
        a, b = small_corpus.load(info.id), again.load(info.id)
        assert np.array_equal(a.audio, b.audio) and np.array_equal(a.displacements, b.displacements)
    other = synthesize_corpus(tmp_path / "other", SynthConfig(subjects=3, sentences=6, seed=1))
    assert corpus_subjects(other) != corpus_subjects(small_corpus)
    with pytest.raises(ValueError, match="already holds"):
        synthesize_corpus(tmp_path / "again", SynthConfig(subjects=3, sentences=6, seed=0))


def test_sentence_assignment_like_vocaset() -> None:
    plan = assign_sentences(12, 40, np.random.default_rng(0))
    assert all(len(p) == 40 and len(set(p)) == 40 for p in plan)
    counts = np.bincount(np.concatenate(plan))
    assert (counts == 12).sum() == 5  # shared by everyone
    shared = counts[(counts > 0) & (counts < 12)]
    assert ((shared >= 3) & (shared <= 5)).mean() > 0.8


def test_subject_profiles_vary() -> None:
    rng = np.random.default_rng(0)
    subs = [random_subject(f"s{k}", rng, k) for k in range(4)]
    assert len({s.voice.name for s in subs}) == 4
    assert len({s.style for s in subs}) == 4
    assert Subject.from_dict(subs[0].to_dict()) == subs[0]


def test_anticipation_and_smoothness_change_timing() -> None:
    from psfa.data.articulation import articulation_tracks, segments_from_phonemes

    phonemes = [("_", 0.0, 0.2), ("w", 0.2, 0.3), ("u:", 0.3, 0.5), ("t", 0.5, 0.58), ("aa", 0.58, 0.8), ("_", 0.8, 1.2)]
    segs = segments_from_phonemes(phonemes)
    t = np.arange(0.0, 1.2, 0.001)
    early, _ = articulation_tracks(segs, t, Style(anticipation=0.06))
    late, _ = articulation_tracks(segs, t, Style(anticipation=0.0))
    shifts = np.arange(0, 120)
    err = [np.abs(early[: len(t) - s] - late[s:]).mean() for s in shifts]
    assert abs(int(shifts[int(np.argmin(err))]) - 60) <= 3  # 60 ms earlier
    smooth, _ = articulation_tracks(segs, t, Style(smoothness=1.6))
    sharp, _ = articulation_tracks(segs, t, Style(smoothness=0.6))
    speed = lambda p: np.abs(np.diff(p, axis=0)).max()  # noqa: E731
    assert speed(smooth) < 0.8 * speed(sharp)


def test_sentence_pool() -> None:
    from psfa.audio.transcript import normalise_transcript
    from psfa.data.sentences import SENTENCES

    normalised = [normalise_transcript(s) for s in SENTENCES]
    assert len(set(normalised)) == len(SENTENCES) >= 100  # distinct even after normalisation (pairing key)
    words = [len(s.split()) for s in SENTENCES]
    assert min(words) >= 4 and max(words) <= 14


def test_mixed_engine_gives_every_second_subject_a_flite_voice_and_keeps_the_others() -> None:
    espeak_only = make_subjects(SynthConfig(subjects=6, seed=3))
    mixed = make_subjects(SynthConfig(subjects=6, seed=3, engine="mixed"))
    assert [type(s.voice) for s in mixed] == [Voice, FliteVoice] * 3
    assert [mixed[k] for k in (0, 2, 4)] == [espeak_only[k] for k in (0, 2, 4)]  # old corpora unchanged
    assert len({s.voice.name for s in mixed if isinstance(s.voice, FliteVoice)}) == 3
    every = make_subjects(SynthConfig(subjects=4, seed=3, engine="flite"))
    assert all(isinstance(s.voice, FliteVoice) for s in every)
    assert [Subject.from_dict(s.to_dict()) for s in mixed] == mixed
    with pytest.raises(ValueError, match="unknown speech engine"):
        SynthConfig(engine="festival")


def test_flite_subject_closes_lips_on_bilabials_and_its_corpus_restyles(tmp_path) -> None:
    topo = get_topology()
    r = render_sentence(TEXT, Subject("f", voice=FliteVoice("awb", stretch=1.1)), seed=1)
    frames = _bilabial_frames(r.phonemes)
    assert len(frames) >= 6 and r.audio.size == r.displacements.shape[0] * 640
    gap = topo.lip_gap(topo.template[None] + r.displacements)
    assert gap[frames].max() < 1.0 and gap.max() > 5.0
    corpus = synthesize_corpus(tmp_path / "c", SynthConfig(subjects=2, sentences=2, seed=0, engine="mixed"))
    subjects = corpus_subjects(corpus)
    assert isinstance(subjects["S02"].voice, FliteVoice) and isinstance(subjects["S01"].voice, Voice)
    clip = next(c for c in corpus if c.subject == "S02")
    assert clip.meta["voice"]["engine"] == "flite"
    np.testing.assert_allclose(restyle(clip, subjects["S02"].style), clip.displacements, atol=1e-5)
