"""The corpus feature cache (psfa.data.features)."""

from __future__ import annotations

import numpy as np

from psfa.audio.features import LogMel
from psfa.data import Clip, Corpus
from psfa.data import features as feature_cache
from psfa.data.features import corpus_features


def test_corpus_features_cache(tmp_path, tone_burst) -> None:
    c = Corpus.create(tmp_path / "c", "toy")
    c.add(Clip(subject="s", sentence="a", transcript="", audio=tone_burst(0.2, total=1.0),
               displacements=np.zeros((25, 2, 3)), topology="toy"))
    f = LogMel()
    x = corpus_features(c, "s__a", f)
    path = c.feature_dir("logmel") / "s__a.npy"
    assert path.is_file() and np.array_equal(np.load(path), x)
    np.save(path, x + 1)  # a cached file is used as is ...
    assert np.array_equal(corpus_features(c, "s__a", f), x + 1)
    changed = LogMel(n_mels=40, fmax=7000.0)  # ... until the settings change
    y = corpus_features(c, "s__a", changed)
    assert not np.array_equal(y, x + 1) and y.shape == x.shape


def test_corpus_features_on_a_read_only_corpus(tmp_path, monkeypatch, tone_burst) -> None:
    c = Corpus.create(tmp_path / "ro", "toy")
    c.add(Clip(subject="s", sentence="a", transcript="", audio=tone_burst(0.2, total=1.0),
               displacements=np.zeros((25, 2, 3)), topology="toy"))

    def refuse(path, data):
        raise PermissionError(13, "read-only file system", str(path))

    monkeypatch.setattr(feature_cache, "atomic_write_bytes", refuse)
    x = corpus_features(Corpus(c.root), "s__a", LogMel())
    assert x.shape == (50, 40) and not any((c.root / "features").glob("**/*.npy"))
