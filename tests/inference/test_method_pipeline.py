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


def test_enroll_keeps_a_share_of_the_fine_tunes_weight_change(recording, tmp_path):
    """``weight_share`` 0.5: every weight of the enrolled model lies halfway between the base's and the
    full fine-tune's (the same deterministic fine-tune run twice), and the job's metrics say so."""
    from psfa.pipeline import enroll
    from psfa.training.checkpoint import load_checkpoint

    base = enroll(recording, tmp_path / "base", preset="tiny", threads=1).checkpoint_dir
    tune = {"init": "base", "max_steps": 8, "lr": 3e-2}
    full = enroll(recording, tmp_path / "full", preset="tiny", base_model=base, threads=1, correct_av_offset=False,
                  overrides=tune)
    half = enroll(recording, tmp_path / "half", preset="tiny", base_model=base, threads=1, correct_av_offset=False,
                  overrides={**tune, "weight_share": 0.5})
    assert half.metrics["weight_share"] == 0.5 and "weight_share" not in full.metrics
    states = [load_checkpoint(p).model.state_dict() for p in (base, full.checkpoint_dir, half.checkpoint_dir)]
    moved = 0
    for name, start in states[0].items():
        if start.is_floating_point():
            np.testing.assert_allclose(states[2][name].numpy(), (start + 0.5 * (states[1][name] - start)).numpy(),
                                       atol=1e-6, err_msg=name)
            moved += int(not np.allclose(states[1][name].numpy(), start.numpy()))
    assert moved > 10  # the fine-tune changed the weights, so the blend is not trivially the base
    assert half.style_code != pytest.approx(full.style_code)  # the style code comes from the blended model


def test_blend_weights_checks_its_share_and_the_architecture():
    from psfa.models.joint import build_model
    from psfa.topology import get_topology
    from psfa.training.blend import blend_weights
    from psfa.training.presets import get_preset

    topo = get_topology("mediapipe468")
    make = lambda cfg: build_model(cfg, topo.template, topo.triangles)  # noqa: E731
    tiny = get_preset("tiny").model
    a, b = make(tiny), make(tiny)
    with pytest.raises(ValueError, match="0..1"):
        blend_weights(a, b, 1.5)
    with pytest.raises(ValueError, match="architecture"):
        blend_weights(a, make(get_preset("fast").model), 0.5)
    before = {k: v.clone() for k, v in b.state_dict().items()}
    blend_weights(a, b, 1.0)
    assert all((before[k] == v).all() for k, v in b.state_dict().items())
    blend_weights(a, b, 0.0)
    assert all((a.state_dict()[k] == v).all() for k, v in b.state_dict().items())


def test_a_soup_enrollment_keeps_the_mean_weights_of_its_seeded_fine_tunes(recording, tmp_path):
    """``soup`` 2: the enrolled model's weights are the mean of the fine-tunes with seeds 0 and 1 (each
    deterministic, run alone to compare), the members' folders are gone, and the metrics count both runs."""
    from psfa.pipeline import enroll
    from psfa.training.checkpoint import load_checkpoint

    base = enroll(recording, tmp_path / "base", preset="tiny", threads=1).checkpoint_dir
    tune = {"init": "base", "max_steps": 8, "lr": 3e-2}
    one = [enroll(recording, tmp_path / f"seed{s}", preset="tiny", base_model=base, threads=1,
                  correct_av_offset=False, overrides={**tune, "seed": s}) for s in (0, 1)]
    soup = enroll(recording, tmp_path / "soup", preset="tiny", base_model=base, threads=1, correct_av_offset=False,
                  overrides={**tune, "soup": 2})
    assert soup.metrics["soup"] == 2 and "soup" not in one[0].metrics
    assert soup.metrics["steps"] == 16 and soup.metrics["steps_planned"] == 16 and soup.metrics["budget_met"]
    assert sorted(p.name for p in (tmp_path / "soup").iterdir() if p.name.startswith("model")) == ["model"]
    states = [load_checkpoint(r.checkpoint_dir).model.state_dict() for r in (*one, soup)]
    differ = 0
    for name, value in states[2].items():
        if value.is_floating_point():
            np.testing.assert_allclose(value.numpy(), ((states[0][name] + states[1][name]) / 2).numpy(),
                                       atol=1e-6, err_msg=name)
            differ += int(not np.allclose(states[0][name].numpy(), states[1][name].numpy()))
    assert differ > 10  # the two seeds fine-tuned differently, so the mean is neither of them


def test_average_weights_checks_the_architecture():
    from psfa.models.joint import build_model
    from psfa.topology import get_topology
    from psfa.training.blend import average_weights
    from psfa.training.presets import get_preset

    topo = get_topology("mediapipe468")
    make = lambda cfg: build_model(cfg, topo.template, topo.triangles)  # noqa: E731
    a, b = make(get_preset("tiny").model), make(get_preset("tiny").model)
    with pytest.raises(ValueError, match="architecture"):
        average_weights(a, [make(get_preset("fast").model)])
    expect = {k: (v + b.state_dict()[k]) / 2 for k, v in a.state_dict().items() if v.is_floating_point()}
    average_weights(a, [b])
    assert all(np.allclose(a.state_dict()[k].numpy(), v.numpy()) for k, v in expect.items())
