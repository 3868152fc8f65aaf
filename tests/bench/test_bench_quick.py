"""What CI runs of the benchmarks: ``psfa bench quality --quick`` and ``psfa bench speed --quick``
(issue 9: each within 5 minutes; asserts only that they run and write well-formed results)."""

from __future__ import annotations

import json

import pytest

from psfa.cli import main

pytestmark = pytest.mark.slow


def test_quality_quick(tmp_path, settings_env, monkeypatch):
    monkeypatch.setenv("PSFA_BENCH_WORK", str(tmp_path / "work"))
    out = tmp_path / "quality"
    assert main(["bench", "quality", "--quick", "--no-real", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["synthetic"]["variants"], "no variant evaluated"
    for name, d in res["synthetic"]["variants"].items():
        assert d["avd_l_mm"] > 0 and d["avd_f_mm"] > 0, name
    assert (out / "report.md").read_text().startswith("#")


def test_speed_quick(tmp_path, settings_env):
    out = tmp_path / "speed"
    assert main(["bench", "speed", "--quick", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["network"] and res["peak_matmul_flops"] > 0
    assert "Machine:" in (out / "report.md").read_text()
