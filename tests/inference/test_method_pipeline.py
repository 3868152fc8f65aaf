"""enroll (preset tiny) on a synthetic recording, then animate: end to end, well under a minute."""

from __future__ import annotations

import time

import numpy as np
import pytest

from psfa.errors import UserError


@pytest.fixture(scope="module")
def recording():
    from psfa.bench.method import synthetic_recording

    rec, _ = synthetic_recording(8.0, seed=3)
    return rec


def test_enroll_tiny_then_animate(recording, tmp_path):
    from psfa.pipeline import animate, enroll, read_style

    seen = []
    t0 = time.perf_counter()
    res = enroll(recording, tmp_path / "work", preset="tiny", progress=lambda s, f: seen.append((s, f)), threads=1)
    took = time.perf_counter() - t0
    assert took < 60, took
    assert len(res.style_code) == 8 and np.isfinite(res.style_code).all()
    assert (res.checkpoint_dir / "model.safetensors").is_file()
    assert read_style(res.checkpoint_dir / "style.json") == pytest.approx(res.style_code)
    assert res.metrics["steps"] == 6 and res.metrics["avd_l_mm_train_clips"] > 0
    fractions = [f for _, f in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert {s for s, _ in seen} >= {"prepare", "train", "style"}

    audio = recording.audio[: 16000 * 3]
    anim = animate(audio, res.checkpoint_dir, res.style_code)
    assert anim.displacements.shape == (75, 468, 3) and anim.fps == 25.0
    np.testing.assert_array_equal(anim.identity, recording.identity)
    streamed = animate(audio, res.checkpoint_dir, res.style_code, chunk=20)
    np.testing.assert_allclose(streamed.displacements, anim.displacements, atol=1e-5)
    with pytest.raises(UserError, match="style code has 3 values"):
        animate(audio, res.checkpoint_dir, [0.0, 1.0, 2.0])


def test_enroll_takes_back_a_share_of_the_mean_pose_shift(recording, tmp_path):
    """A fine-tuning enrollment with ``pose_anchor`` 0.5 moves the model's mean pose over the enrollment
    audio half-way back to the base model's: afterwards base mean - enrolled mean == the stored offset
    (which is half the shift the fine-tune made), and the job's metrics say how much was taken back."""
    import torch

    from psfa.data.corpus import Corpus
    from psfa.pipeline import _style_of, animate, enroll
    from psfa.training.checkpoint import load_checkpoint

    base = enroll(recording, tmp_path / "base", preset="tiny", threads=1).checkpoint_dir
    res = enroll(recording, tmp_path / "work", preset="tiny", base_model=base, threads=1, correct_av_offset=False,
                 overrides={"init": "base", "pose_anchor": 0.5, "max_steps": 8, "lr": 3e-2})
    anchor = res.metrics["pose_anchor"]
    assert anchor["share"] == 0.5 and anchor["mean_mm"] > 0
    corpus = Corpus(tmp_path / "work" / "corpus")
    means = []
    for path in (base, res.checkpoint_dir):
        ck = load_checkpoint(path)
        anim = animate(recording.audio, path, _style_of(ck, corpus, "subject"), precision="fp32")
        means.append(anim.displacements.mean(axis=0))
    offset = load_checkpoint(res.checkpoint_dir).model.decomposition.decoder.get_buffer("offset").numpy()
    np.testing.assert_allclose(means[0] - means[1], offset, atol=2e-4)
    assert float(np.linalg.norm(offset, axis=-1).mean()) == pytest.approx(anchor["mean_mm"], abs=1e-3)
    assert torch.count_nonzero(load_checkpoint(base).model.decomposition.decoder.get_buffer("offset")) == 0
