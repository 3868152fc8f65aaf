"""Enroll with a companion model (:mod:`psfa.inference.companion`): two fine-tunes of the subject, one
animation that is the mean of their displacements, closed on /p b m/ after averaging; the worker's cached
path animates the same."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.errors import UserError


@pytest.fixture(scope="module")
def recording():
    from psfa.bench.method import synthetic_recording

    rec, _ = synthetic_recording(8.0, seed=3)
    return rec


@pytest.fixture(scope="module")
def bases(recording, tmp_path_factory):
    """Two tiny bases trained with different seeds: the base and the companion base."""
    from psfa.pipeline import enroll

    root = tmp_path_factory.mktemp("bases")
    return tuple(enroll(recording, root / f"seed{s}", preset="tiny", threads=1, overrides={"seed": s}).checkpoint_dir
                 for s in (0, 1))


@pytest.fixture(scope="module")
def enrolled(recording, bases, tmp_path_factory):
    from psfa.pipeline import enroll

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PSFA_COMPANION_MODEL_DIR", str(bases[1]))
        return enroll(recording, tmp_path_factory.mktemp("work"), preset="tiny", base_model=bases[0], threads=1,
                      correct_av_offset=False,
                      overrides={"init": "base", "companion_lr": 1e-3, "max_steps": 4, "pose_anchor": 0.5})


def test_enroll_fine_tunes_the_companion_base_too_and_records_both_budgets(enrolled, bases):
    from psfa.inference.companion import companion_dir
    from psfa.training.checkpoint import read_meta

    folder = companion_dir(enrolled.checkpoint_dir)
    assert folder == enrolled.checkpoint_dir / "companion"
    comp = enrolled.metrics["companion"]
    assert (comp["base"], comp["lr"], comp["steps"], comp["steps_planned"], comp["budget_met"]) == (
        bases[1].name, 1e-3, 4, 4, True)
    assert comp["pose_anchor"]["share"] == 0.5 and comp["avd_l_mm_train_clips"] > 0
    # the style version's figures count both fine-tunes
    assert (enrolled.metrics["steps"], enrolled.metrics["steps_planned"], enrolled.metrics["budget_met"]) == (8, 8, True)
    meta = read_meta(folder)
    assert len(meta["style_code"]) == 8 and meta["subject"] == "subject"
    assert meta["style_code"] != enrolled.style_code  # its own code, from its own style encoder


def test_animation_is_the_mean_of_the_two_models(enrolled, recording):
    from psfa.audio.features import get_featurizer
    from psfa.inference.companion import predict
    from psfa.pipeline import animate, animate_loaded, load_companion
    from psfa.training.checkpoint import load_checkpoint

    audio = recording.audio[: 16000 * 3]
    anim = animate(audio, enrolled.checkpoint_dir, enrolled.style_code)
    assert anim.info["models"] == 2 and anim.displacements.shape == (75, 468, 3)
    ck = load_checkpoint(enrolled.checkpoint_dir)
    first = animate_loaded(audio, ck, get_featurizer(ck.featurizer), enrolled.style_code)
    assert first.info["models"] == 1
    second = predict(load_companion(enrolled.checkpoint_dir), audio)
    assert np.abs(first.displacements - second).mean() > 1e-3  # two different models
    np.testing.assert_allclose(anim.displacements, 0.5 * (first.displacements + second), atol=1e-5)
    streamed = animate(audio, enrolled.checkpoint_dir, enrolled.style_code, chunk=20)
    np.testing.assert_allclose(streamed.displacements, anim.displacements, atol=1e-5)
    # another style (a mix, another subject's): the companion knows only its subject's, so the first model
    other = list(np.asarray(enrolled.style_code) * 0.5)
    mixed = animate(audio, enrolled.checkpoint_dir, other)
    assert mixed.info["models"] == 1
    np.testing.assert_allclose(mixed.displacements, animate_loaded(audio, ck, get_featurizer(ck.featurizer),
                                                                   other).displacements, atol=1e-6)


def test_models_first_animates_with_the_first_model_alone(enrolled, recording):
    """A latency-bound caller asks for ``first``: the first model's animation, as if enrolled without a
    companion; a value other than ``all`` / ``first`` is a clear error."""
    from psfa.audio.features import get_featurizer
    from psfa.pipeline import animate, animate_loaded
    from psfa.training.checkpoint import load_checkpoint

    audio = recording.audio[: 16000 * 2]
    ck = load_checkpoint(enrolled.checkpoint_dir)
    first = animate(audio, enrolled.checkpoint_dir, enrolled.style_code, models="first")
    assert first.info["models"] == 1
    want = animate_loaded(audio, ck, get_featurizer(ck.featurizer), enrolled.style_code).displacements
    np.testing.assert_allclose(first.displacements, want, atol=1e-6)
    both = animate(audio, enrolled.checkpoint_dir, enrolled.style_code, models="all")
    assert both.info["models"] == 2 and np.abs(both.displacements - first.displacements).mean() > 1e-4
    with pytest.raises(UserError, match="models must be one of all, first; got 'both'"):
        animate(audio, enrolled.checkpoint_dir, enrolled.style_code, models="both")


def test_cli_animates_a_paired_style_with_both_or_the_first_model(enrolled, recording, tmp_path, capsys):
    import json

    from psfa.cli import main
    from psfa.export.wav import write_wav

    wav = write_wav(tmp_path / "speech.wav", recording.audio[: 16000 * 2], 16000)
    said = {}
    for models in ("all", "first"):
        assert main(["animate", str(wav), "--model", str(enrolled.checkpoint_dir), "--models", models,
                     "-o", str(tmp_path / f"{models}.npz")]) == 0
        said[models] = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["models"]
    assert said == {"all": 2, "first": 1}
    with pytest.raises(SystemExit) as bad:  # argparse: one line on stderr, exit 2
        main(["animate", str(wav), "--model", str(enrolled.checkpoint_dir), "--models", "both", "-o", "x.npz"])
    assert bad.value.code == 2 and "invalid choice: 'both'" in capsys.readouterr().err


def test_closures_apply_to_the_mean(enrolled):
    """With a transcript, the averaged animation is closed on the aligned /p b m/ (the first model's
    closure shape), not each model before averaging."""
    from psfa.pipeline import animate, close_bilabials
    from psfa.training.checkpoint import load_checkpoint
    from worker.tts import synthesize

    text = "Bob bought a map of the big promenade."
    audio = synthesize(text)
    plain = animate(audio, enrolled.checkpoint_dir, enrolled.style_code)
    closed = animate(audio, enrolled.checkpoint_dir, enrolled.style_code, transcript=text)
    expected, summary = close_bilabials(plain.displacements, audio, text, load_checkpoint(enrolled.checkpoint_dir))
    assert summary["segments"] > 0 and closed.info["closures"]["segments"] == summary["segments"]
    np.testing.assert_allclose(closed.displacements, expected, atol=1e-5)


def test_worker_cache_animates_as_the_pipeline(enrolled, recording, tmp_path):
    from psfa.pipeline import animate
    from psfa.settings import Settings
    from service.registry.db import Registry
    from service.storage.local import LocalStorage
    from worker import inference as cached
    from worker.context import WorkerContext

    settings = Settings(data_dir=tmp_path)
    ctx = WorkerContext(settings, Registry(settings.resolved_database_url), LocalStorage(tmp_path / "artifacts"))
    audio = recording.audio[: 16000 * 2]
    got = cached.animate(ctx, audio, enrolled.checkpoint_dir, enrolled.style_code)
    want = animate(audio, enrolled.checkpoint_dir, enrolled.style_code)
    assert got.info["models"] == 2
    np.testing.assert_allclose(got.displacements, want.displacements, atol=1e-5)
    alone = cached.animate(ctx, audio, enrolled.checkpoint_dir, enrolled.style_code, models="first")
    assert alone.info["models"] == 1
    np.testing.assert_allclose(alone.displacements, animate(audio, enrolled.checkpoint_dir, enrolled.style_code,
                                                            models="first").displacements, atol=1e-6)
    assert {k for k in ctx.models if not k.startswith("featurizer:")} == {
        str(enrolled.checkpoint_dir.resolve()), str((enrolled.checkpoint_dir / "companion").resolve())}


def test_a_missing_companion_base_is_a_clear_error(recording, bases, tmp_path, monkeypatch):
    from psfa.pipeline import enroll

    monkeypatch.setenv("PSFA_COMPANION_MODEL_DIR", str(tmp_path / "nowhere"))
    with pytest.raises(UserError, match="nowhere") as err:
        enroll(recording, tmp_path / "work", preset="tiny", base_model=bases[0], threads=1, correct_av_offset=False,
               overrides={"init": "base", "companion_lr": 1e-3, "max_steps": 2})
    assert err.value.code == "no-base-model"
