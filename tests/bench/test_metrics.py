"""Benchmark metrics and report writing on hand-made arrays (no training)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from psfa.bench import metrics as M
from psfa.bench.report import fmt, ordering_check, table, write_results
from psfa.topology import get_topology


@pytest.fixture(scope="module")
def topo():
    return get_topology()


def test_avd_is_mean_vertex_distance_over_the_region(topo):
    gt = np.zeros((4, topo.num_vertices, 3), np.float32)
    pred = gt.copy()
    lips = topo.regions["lips"]
    pred[:, lips, 0] = 3.0  # lips off by 3 mm, the rest exact
    err = M.region_errors(pred, gt, topo)
    assert err.avd_l == pytest.approx(3.0)
    face_share = np.isin(topo.regions["face"], lips).mean()
    assert err.avd_f == pytest.approx(3.0 * face_share, rel=1e-5)
    assert err.frames == 4
    pooled = M.pooled([M.RegionErrors(1.0, 2.0, 1), M.RegionErrors(3.0, 4.0, 3)])
    assert (pooled.avd_l, pooled.avd_f, pooled.frames) == (2.5, 3.5, 4)


def test_closure_threshold_and_recall():
    gt = [np.array([5, 5, 0.2, 0.1, 5, 5, 0.3, 5, 6, 6], np.float32)]
    spans = [[(2, 4), (6, 7), (8, 10)]]  # two closures, one open "bilabial"
    thr = M.closure_threshold(gt, spans)
    assert thr.closed_mm == pytest.approx(0.3) and thr.open_mm == pytest.approx(5.0)
    assert thr.threshold_mm == pytest.approx(2.65)
    pred = [np.array([5, 5, 1.0, 1.0, 5, 5, 4.0, 5, 6, 6], np.float32)]
    res = M.closure_metrics(pred, gt, spans, thr.threshold_mm)
    assert res.segments == 3 and res.gt_closures == 2
    assert res.recall == pytest.approx(0.5)
    assert res.gap_error_mm == pytest.approx((0.9 + 3.7 + 0.0) / 3)
    assert res.false_closure_rate == 0.0  # every open frame outside the segments stays open
    shut = M.closure_metrics([np.zeros(10, np.float32)], gt, spans, thr.threshold_mm)
    assert shut.recall == 1.0 and shut.false_closure_rate == 1.0  # a mouth that never opens


def test_nearest_style_accuracy():
    refs = {"a": np.array([0.0, 0.0]), "b": np.array([10.0, 0.0])}
    codes = np.array([[1.0, 0.0], [9.0, 1.0], [6.0, 0.0]])
    assert M.nearest_style_accuracy(codes, ["a", "b", "a"], refs) == pytest.approx(2 / 3)


def test_ordering_check_and_strict_json(tmp_path):
    holds, text = ordering_check({"full": 1.0, "style-embedding": 1.1, "baseline": 1.2, "naive-style-encoder": 1.3})
    assert holds is True
    holds, text = ordering_check({"full": 1.5, "baseline": 1.2})
    assert holds is False and "NOT" in text
    assert ordering_check({"full": 1.0})[0] is None
    path = write_results(tmp_path / "r.json", {"a": float("nan"), "b": [np.float32(1.5), math.inf]})
    assert json.loads(path.read_text()) == {"a": None, "b": [1.5, None]}
    assert fmt(float("nan")) == "n/a" and "| x |" in table(["x"], [[1]])


def test_error_breakdown_separates_offset_gain_and_jitter(topo):
    """Truth: a lip opening over time on top of a constant pose; predictions that get one thing wrong
    each: the breakdown's oracles take exactly that thing away."""
    t = 200
    lips = topo.regions["lips"]
    wave = np.sin(np.linspace(0, 12 * np.pi, t))
    gt = np.zeros((t, topo.num_vertices, 3), np.float32)
    gt[:, lips, 1] = 2.0 + 3.0 * wave[:, None]  # 2 mm mean pose + 3 mm motion
    half = gt.copy()
    half[:, lips, 1] = 1.5 * wave[:, None]  # right timing, half the motion, no mean pose
    b = M.error_breakdown(half, gt, topo)
    assert b["as_is"] > b["oracle_offset"] > b["oracle_gain"] == pytest.approx(0.0, abs=1e-6)
    assert b["gain"] == pytest.approx(2.0, rel=1e-5)
    assert b["session_mean"] < 1.0  # the mean pose alone beats the neutral face here
    jitter = gt + np.random.default_rng(0).normal(0, 1.0, gt.shape).astype(np.float32) * np.isin(
        np.arange(topo.num_vertices), lips)[None, :, None]
    j = M.error_breakdown(jitter, gt, topo, sigmas=(1.0, 2.0))
    assert j["smooth_1"] < j["as_is"] and j["smooth_2"] < j["as_is"]
    assert M.error_breakdown(gt, gt, topo)["as_is"] == pytest.approx(0.0, abs=1e-6)
    smooth = M.temporal_gaussian(np.ones((10, 3)), 2.0)
    assert smooth.shape == (10, 3) and np.allclose(smooth, 1.0)
