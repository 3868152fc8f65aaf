from __future__ import annotations

import numpy as np
import pytest

from psfa.data import Clip, Corpus, CorpusError
from psfa.data.clip import resample_motion


def _clip(subject="s1", sentence="a", t=10, n=5) -> Clip:
    rng = np.random.default_rng(0)
    return Clip(subject=subject, sentence=sentence, transcript="Hello, World!", audio=rng.normal(size=t * 640),
                displacements=rng.normal(size=(t, n, 3)), topology="toy", source="test")


def test_roundtrip(tmp_path) -> None:
    c = Corpus.create(tmp_path / "c", "toy")
    clip = _clip()
    clip.meta = {"style": [1, 2]}
    c.add(clip)
    back = Corpus(tmp_path / "c").load(clip.clip_id)
    assert np.array_equal(back.displacements, clip.displacements) and np.array_equal(back.audio, clip.audio)
    assert back.meta == {"style": [1, 2]} and back.normalised_transcript == "hello world"
    assert Corpus(tmp_path / "c").subjects == ["s1"]


def test_rebuild_holds_exactly_the_new_clips(tmp_path) -> None:
    stale = _clip(sentence="old")
    stale.topology = "other"
    Corpus.create(tmp_path / "c", "other").add(stale)
    (tmp_path / "c" / "features").mkdir()  # a stale feature cache goes too
    c = Corpus.rebuild(tmp_path / "c", "toy", [_clip(sentence="b"), _clip(sentence="a")])
    back = Corpus(tmp_path / "c")
    assert back.topology == c.topology == "toy" and [i.id for i in back.infos] == ["s1__a", "s1__b"]
    assert sorted(p.name for p in (tmp_path / "c" / "clips").iterdir()) == ["s1__a.npz", "s1__b.npz"]
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == ["clips", "index.json"]
    assert Corpus.rebuild(tmp_path / "c", "toy", []).infos == []


def test_errors(tmp_path) -> None:
    with pytest.raises(CorpusError, match="not a corpus"):
        Corpus(tmp_path)
    c = Corpus.create(tmp_path / "c", "toy")
    other = _clip()
    other.topology = "other"
    with pytest.raises(CorpusError, match="topology"):
        c.add(other)
    with pytest.raises(ValueError, match="subject id"):
        _clip(subject="../evil")
    bad = _clip()
    with pytest.raises(ValueError, match="NaN"):
        Clip(subject="s", sentence="b", transcript="", audio=np.zeros(10), displacements=np.full((2, 3, 3), np.nan), topology="toy")
    (tmp_path / "c" / "index.json").write_text("{")
    with pytest.raises(CorpusError, match="malformed"):
        Corpus(tmp_path / "c")
    assert bad.num_frames == 10


def test_resample_motion_60_to_25() -> None:
    t = np.arange(120) / 60.0  # 2 s at 60 fps of a ramp
    motion = np.stack([t, 2 * t], axis=1)[:, :, None].repeat(3, axis=2)  # (T, 2, 3)
    out = resample_motion(motion, 60, 25)
    assert out.shape == (50, 2, 3)
    assert np.allclose(out[:, 0, 0], np.arange(50) / 25.0, atol=1e-9)
