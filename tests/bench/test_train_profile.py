"""The training-step profiler (psfa.bench.train_profile): categories and a real profile of `tiny`."""

from __future__ import annotations

import json

import pytest

from psfa.bench.train_profile import ProfileConfig, category, run


@pytest.mark.parametrize("op, expected", [
    ("aten::mm", "matmul / conv"), ("aten::convolution_backward", "matmul / conv"),
    ("aten::index_add_", "spiral / index gather"), ("aten::index_select", "spiral / index gather"),
    ("aten::bernoulli_", "dropout"), ("aten::threshold_backward", "element-wise"),
    ("aten::t", "copies / layout"), ("aten::_foreach_mul_", "optimizer (Adam)"),
    ("aten::native_layer_norm_backward", "normalisation"), ("aten::something_new", "other"),
])
def test_operator_categories(op, expected) -> None:
    assert category(op) == expected


def test_profile_of_a_tiny_training_step(tmp_path) -> None:
    res = run(tmp_path / "out", False, ProfileConfig(presets=("tiny",), steps=1, top=5), work=tmp_path / "w")
    tiny = res["presets"]["tiny"]
    assert tiny["windows_per_second_median"] > 0 and tiny["windows_per_step"] > 0
    assert sum(c["share"] for c in tiny["categories"].values()) == pytest.approx(1.0, abs=0.01)
    assert tiny["categories"]["matmul / conv"]["share"] > 0.05  # a network step does multiply
    assert len(tiny["top_ops"]) == 5 and tiny["top_ops"][0]["ms"] >= tiny["top_ops"][-1]["ms"]
    saved = json.loads((tmp_path / "out" / "train_profile.json").read_text())
    assert saved["presets"]["tiny"]["ops_per_step"] == tiny["ops_per_step"]
    md = (tmp_path / "out" / "train_profile.md").read_text()
    assert "| matmul / conv |" in md
    # the FLOP bound: the step's matmul work per window against the sgemm peak of the same run
    assert tiny["matmul_gflop_per_window"] > 0 and res["peak_matmul_gflops"] > 0
    bound = round(res["peak_matmul_gflops"] / tiny["matmul_gflop_per_window"], 1)
    assert f"| windows/s if every matmul ran at the sgemm peak ({res['peak_matmul_gflops']} GFLOP/s) | {bound}" in md
