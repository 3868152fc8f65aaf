from __future__ import annotations

import numpy as np
import pytest
import torch

from psfa.audio.features import LogMel
from psfa.data import Clip, Corpus, CorpusError
from psfa.data.sampler import PairSampler
from psfa.data.synth import corpus_subjects, restyle


@pytest.fixture(scope="module")
def lonely_corpus(tmp_path_factory, small_corpus):
    """One clip whose sentence nobody else says (exercises the same-subject branch)."""
    src = small_corpus.load(small_corpus.infos[0].id)
    c = Corpus.create(tmp_path_factory.mktemp("lonely") / "c", small_corpus.topology)
    c.add(Clip(subject=src.subject, sentence="solo", transcript="nobody else says this", audio=src.audio,
               displacements=src.displacements, topology=src.topology, source="test"))
    return c


def test_batches_have_the_contract_shapes(small_corpus, lonely_corpus) -> None:
    feat = LogMel()
    s = PairSampler([small_corpus, lonely_corpus], feat, batch_pairs=4, seed=0)
    assert s.subjects == ["S01", "S02", "S03"]
    assert len(s) == -(-len(s.windows) // 4)
    n = 0
    saw_same = saw_cross = False
    for b in s:
        B = b.motion_i.shape[0]
        assert b.motion_i.shape == b.motion_j.shape == b.target_i.shape == b.target_j.shape == (B, 28, 468, 3)
        assert b.audio_i.shape == b.audio_j.shape == (B, 28, 16, 40)
        assert b.subject_i.dtype == torch.long and b.same_style.dtype == torch.bool
        assert b.motion_i.dtype == torch.float32 and b.audio_i.dtype == torch.float32
        same = b.same_style
        assert torch.equal(b.target_i[same], b.motion_i[same]) and torch.equal(b.target_j[same], b.motion_j[same])
        assert torch.equal(b.subject_i[same], b.subject_j[same])
        assert (b.subject_i[~same] != b.subject_j[~same]).all()
        saw_same |= bool(same.any())
        saw_cross |= bool((~same).any())
        n += 1
    assert n == len(s) and saw_same and saw_cross


def test_cross_subject_targets_approach_the_exact_swap(small_corpus) -> None:
    """target_i (DTW-warped partner motion) is much closer to the exact ground truth than motion_i is."""
    s = PairSampler([small_corpus], LogMel(), batch_pairs=8, seed=3)
    subjects = corpus_subjects(small_corpus)
    b = next(iter(s))
    errs_target, errs_input = [], []
    from psfa.topology import get_topology

    lips = get_topology().regions["lips"]
    order = np.random.default_rng([3, 0]).permutation(len(s.windows))[:8]
    for row, w in enumerate(order):
        k, start = s.windows[int(w)]
        clip = small_corpus.load(s.refs[k].id)
        style_j = subjects[s.subjects[int(b.subject_j[row])]].style
        truth = restyle(clip, style_j)[start:start + 28]
        assert np.array_equal(b.motion_i[row].numpy(), clip.displacements[start:start + 28])
        errs_target.append(np.linalg.norm(b.target_i[row].numpy() - truth, axis=-1)[:, lips].mean())
        errs_input.append(np.linalg.norm(b.motion_i[row].numpy() - truth, axis=-1)[:, lips].mean())
    assert np.median(errs_target) < 0.6 * np.median(errs_input), (errs_target, errs_input)


def test_closed_lip_masks_follow_the_clips_lip_gap(small_corpus, lonely_corpus) -> None:
    from psfa.topology import get_topology

    s = PairSampler([small_corpus, lonely_corpus], LogMel(), 4, seed=1, closure_level=0.25)
    topo = get_topology(small_corpus.topology)
    for k in range(len(s.refs)):
        clip = small_corpus.load(s.refs[k].id) if s.refs[k].corpus == 0 else lonely_corpus.load(s.refs[k].id)
        rest = clip.identity if clip.identity is not None else topo.template
        gap = topo.lip_gap(rest[None] + clip.displacements)
        mask = s.closed(k).astype(bool)
        assert 0.02 < mask.mean() < 0.6  # some frames, not most
        assert gap[mask].max() < gap[~mask].min()  # exactly the narrowest gaps
    saw_same = saw_cross = False
    for b in s:
        assert b.closed_i.shape == b.closed_ti.shape == b.motion_i.shape[:2]
        same = b.same_style
        assert torch.equal(b.closed_ti[same], b.closed_i[same]) and torch.equal(b.closed_tj[same], b.closed_j[same])
        saw_same |= bool(same.any())
        saw_cross |= bool((~same).any())
    assert saw_same and saw_cross
    assert next(iter(PairSampler([small_corpus], LogMel(), 2))).closed_i is None


def test_sampler_is_seeded_and_filters_subjects(small_corpus) -> None:
    a = next(iter(PairSampler([small_corpus], LogMel(), 3, seed=5)))
    b = next(iter(PairSampler([small_corpus], LogMel(), 3, seed=5)))
    assert all(x is None and y is None or torch.equal(x, y) for x, y in zip(vars(a).values(), vars(b).values()))
    s = PairSampler([small_corpus], LogMel(), 3, seed=5, subjects=["S02", "S01"])
    batch = next(iter(s))
    assert s.subjects == ["S02", "S01"] and set(batch.subject_i.tolist()) <= {0, 1}
    assert {s.refs[k].subject for k, _ in s.windows} == {"S01", "S02"}
    with pytest.raises(CorpusError, match="not in the corpora"):
        PairSampler([small_corpus], LogMel(), 3, subjects=["nobody"])


def test_alignments_are_cached(small_corpus, monkeypatch) -> None:
    s = PairSampler([small_corpus], LogMel(), 4, seed=0)
    k = next(iter(s.peers))
    d = s.peers[k][0]
    first = s.alignments.maps(s.refs[k], s.refs[d])
    assert first[0].shape == (s.refs[k].frames,) and np.all(np.diff(first[0]) >= 0)
    assert any((small_corpus.root / "alignments" / "logmel").glob("*.npz"))
    import psfa.data.pairing as pairing

    monkeypatch.setattr(pairing, "video_time_map", lambda *a, **k: (_ for _ in ()).throw(AssertionError("recomputed")))
    fresh = PairSampler([small_corpus], LogMel(), 4, seed=0)
    seen = []
    fresh.prepare(progress=lambda stage, f: seen.append(f))  # everything is on disk already
    assert seen[-1] == 1.0 and len(fresh._features) == len(fresh.refs)
    back = fresh.alignments.maps(fresh.refs[d], fresh.refs[k])  # reversed order, read from disk
    assert np.allclose(back[0], first[1]) and np.allclose(back[1], first[0])


def test_corpus_repeats_multiply_that_corpus_windows(small_corpus, lonely_corpus) -> None:
    plain = PairSampler([small_corpus, lonely_corpus], LogMel(), batch_pairs=4, seed=0)
    twice = PairSampler([small_corpus, lonely_corpus], LogMel(), batch_pairs=4, seed=0, repeats=(1, 3))
    lonely = sum(1 for k, _ in plain.windows if plain.refs[k].corpus == 1)
    assert lonely > 0
    assert len(twice.windows) == len(plain.windows) + 2 * lonely
    with pytest.raises(ValueError):
        PairSampler([small_corpus], LogMel(), batch_pairs=4, repeats=(0,))


def test_augmented_batches_read_degraded_features_of_the_same_clip(small_corpus) -> None:
    from psfa.audio.augment import AugmentConfig

    clean = PairSampler([small_corpus], LogMel(), batch_pairs=8, seed=5)
    aug = PairSampler([small_corpus], LogMel(), batch_pairs=8, seed=5, augment=AugmentConfig(variants=3))
    a, b = next(iter(clean)), next(iter(aug))
    assert torch.equal(a.motion_i, b.motion_i)  # same windows, same motion: only the audio features differ
    differs = (a.audio_i - b.audio_i).abs().flatten(1).amax(1) > 1e-4
    assert differs.any() and not differs.all()  # some windows drew the clean variant, some a degraded one
    variants = aug.variants(0)
    assert len(variants) == 3 and all(v.shape == variants[0].shape for v in variants)
    again = PairSampler([small_corpus], LogMel(), batch_pairs=8, seed=5, augment=AugmentConfig(variants=3))
    assert torch.equal(next(iter(again)).audio_i, b.audio_i)  # cached on disk, deterministic
