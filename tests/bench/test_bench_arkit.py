"""``psfa.bench.arkit``: the figures' plumbing (no shared data needed)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from psfa.bench.arkit import (
    ArkitBenchConfig,
    bilabial_rise,
    closure_cues,
    control_spans,
    run,
    sparse_weights,
    weight_errors,
)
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


def test_closure_cues_classify_segments_and_measure_the_closing_ones() -> None:
    gap = np.full(40, 5.0)
    chin = np.zeros(40)
    upper = np.zeros(40)
    gap[5:8], chin[2:5], chin[5:8] = 0.0, -2.0, -1.0  # closes; the chin keeps half of its drop
    gap[14:20] = 0.2  # already closed in the frames before the segment [17, 19)
    gap[30:32] = 4.8  # hardly falls and never reaches the closed level (0)
    upper[5:8] = (-0.5, -0.1, -0.1)
    c = closure_cues(gap, chin, upper, [(5, 8), (17, 19), (30, 32), (0, 3)], closed_gap=0.0)
    assert (c["segments"], c["closes"], c["closed_before"], c["never_closes"], c["other"]) == (3, 1, 1, 1, 0)
    assert c["gap_mm"]["mean"] == 0.0 and c["chin_mm"]["mean"] == -1.0 and c["chin_before_mm"] == -2.0
    assert c["chin_kept"] == 0.5 and c["upper_lip_mm"]["mean"] == -0.5  # frame 5 is the first smallest gap


def test_bilabial_rise_slack_and_control_spans() -> None:
    w = np.zeros((30, 52))
    w[11, INDEX["mouthClose"]] = 0.3  # one frame before the aligned segment [12, 15)
    assert bilabial_rise(w, [(12, 15)])["rise_rate"] == 0.0
    assert bilabial_rise(w, [(12, 15)], slack=1)["rise_rate"] == 1.0
    ctrl = control_spans(60, [(12, 15), (40, 42)], draws=5)
    assert len(ctrl) == 10 and all(b - a in (2, 3) for a, b in ctrl)
    # each span and its 3 frames before stay 4 frames clear of both segments
    assert all(a >= 3 and (b <= 8 or a - 3 >= 19) and (b <= 36 or a - 3 >= 46) for a, b in ctrl)
