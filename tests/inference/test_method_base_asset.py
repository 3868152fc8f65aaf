"""The shipped base checkpoint loads, is the ``base`` network and animates."""

from __future__ import annotations

import numpy as np

from psfa.pipeline import default_base_model
from psfa.training.checkpoint import load_checkpoint
from psfa.training.presets import get_preset


def test_shipped_base_model_is_usable(settings_env):
    path = default_base_model()
    assert path.name == "base" and path.parent.name == "assets"
    total = sum(f.stat().st_size for f in path.iterdir())
    assert total < 5_000_000
    ck = load_checkpoint(path)
    assert ck.model.config == get_preset("base").model and ck.topology.name == "mediapipe468"
    assert ck.meta["preset"] == "base" and ck.meta["styles"]
    from psfa.pipeline import animate

    audio = (0.05 * np.random.default_rng(0).standard_normal(16000)).astype(np.float32)
    anim = animate(audio, path, next(iter(ck.meta["styles"].values())))
    assert anim.displacements.shape == (25, 468, 3) and np.isfinite(anim.displacements).all()


def test_the_phoneme_recogniser_base_is_a_shippable_base_network():
    """``psfa/assets/base_phonectc``: the companion base of the ensemble study
    (docs/benchmarks/quality-enroll-ensemble) is the ``base`` network on ``logmel+phonectc`` (40 + 191
    features), trained on shippable data only, with a card naming the recogniser, and it animates."""
    from dataclasses import replace

    from psfa.pipeline import animate, default_companion_model

    path = default_companion_model()
    assert path == default_base_model().parent / "base_phonectc"
    assert get_preset("fast").companion_lr == 3e-4  # the service's enrollments fine-tune it too
    assert sum(f.stat().st_size for f in path.iterdir()) < 5_000_000
    ck = load_checkpoint(path)
    base = get_preset("base").model
    assert ck.featurizer == "logmel+phonectc" and ck.meta["preset"] == "base"
    assert ck.model.config == replace(base, audio=replace(base.audio, feature_dim=40 + 191))
    card = (path / "MODEL_CARD.md").read_text()
    assert "hama" in card and "May it be shipped?\n\nYes" in card and "measure-only" not in card
    audio = (0.05 * np.random.default_rng(0).standard_normal(16000)).astype(np.float32)
    anim = animate(audio, path, next(iter(ck.meta["styles"].values())))
    assert anim.displacements.shape == (25, 468, 3) and np.isfinite(anim.displacements).all()
