"""``psfa.bench.arkit``: the figures' plumbing (no shared data needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from psfa.bench.arkit import ArkitBenchConfig, bilabial_rise, run, sparse_weights, weight_errors
from psfa.export.arkit.names import INDEX


def test_quick_run_without_shared_data(tmp_path: Path) -> None:
    cfg = ArkitBenchConfig(frames=100, repeats=2, clips=())
    results = run(tmp_path, quick=True, config=cfg, shared_data=tmp_path / "absent")
    assert results["speed"]["frames"] == 100 and results["speed"]["fps_median"] > 0
    assert "round_trip" not in results and results["notes"]
    assert json.loads((tmp_path / "arkit.json").read_text())["rig"]["version"]
    assert "frames/s" in (tmp_path / "arkit.md").read_text()


def test_weight_sets_and_errors() -> None:
    w = sparse_weights(50, 0, max_active=3)
    on = (w > 0).sum(axis=1)
    assert on.min() >= 1 and on.max() <= 3 and (w[:, INDEX["tongueOut"]] == 0).all()
    e = weight_errors(w, w)
    assert e["mae"] == 0.0 and len(e["per_shape"]) == 51


def test_bilabial_rise() -> None:
    w = np.zeros((30, 52))
    w[12:15, INDEX["mouthClose"]] = 0.3  # rises in the first segment only
    r = bilabial_rise(w, [(12, 15), (22, 25), (0, 2)])
    assert r == {"segments": 2, "rise_rate": 0.5}
