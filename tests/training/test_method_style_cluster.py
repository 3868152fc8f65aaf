"""After a short training on the synthetic corpus, style codes of one subject cluster."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from psfa.inference.style import extract_style
from psfa.training.checkpoint import load_checkpoint
from psfa.training.loop import train
from psfa.training.presets import get_preset


@pytest.mark.slow
def test_same_subject_codes_are_closer_than_other_subjects(tmp_path):
    from psfa.data.synth import make_corpus

    corpus = make_corpus(tmp_path / "corpus", subjects=3, sentences=4, seed=2)
    train(get_preset("tiny", max_steps=150, epochs=1000), [corpus], tmp_path / "ck", threads=1)
    model = load_checkpoint(tmp_path / "ck").model
    codes = {c.id: (c.subject, extract_style(model, corpus.load(c.id).displacements)) for c in corpus.infos}
    same, other = [], []
    for (sa, a), (sb, b) in itertools.combinations(codes.values(), 2):
        (same if sa == sb else other).append(float(np.linalg.norm(a - b)))
    assert np.mean(same) < np.mean(other), (np.mean(same), np.mean(other))
    # and nearest-neighbour identification beats chance (1/3) by a margin
    ids = list(codes)
    hits = 0
    for k in ids:
        dists = [(np.linalg.norm(codes[k][1] - codes[j][1]), codes[j][0]) for j in ids if j != k]
        hits += min(dists)[1] == codes[k][0]
    assert hits / len(ids) > 0.6
