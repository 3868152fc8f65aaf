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
