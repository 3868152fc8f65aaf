"""The method / swap report re-renders the committed reports from their committed results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from psfa.bench.method_report import method_markdown
from psfa.bench.report import write_markdown

DOCS = Path(__file__).resolve().parents[2] / "docs" / "benchmarks"


@pytest.mark.parametrize("results, report", [("swap/results.json", "swap/report.md"),
                                             ("speed/method/method.json", "speed/method/method.md")])
def test_committed_report_renders_unchanged(tmp_path, results, report):
    """Same text; the shared writer ends a file with one newline where the committed files end with two."""
    out = write_markdown(tmp_path / "report.md", method_markdown(json.loads((DOCS / results).read_text())))
    assert out.read_text() == (DOCS / report).read_text().rstrip() + "\n"


def test_method_run_writes_through_the_shared_writer(tmp_path):
    """method.json is strict JSON (no NaN), and the report renders a missing figure as n/a."""
    from psfa.bench.method import run

    res = run(tmp_path, True, parts=("params",), work=tmp_path / "work")
    on_disk = json.loads((tmp_path / "method.json").read_text(),
                         parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert on_disk["parameters"] == res["parameters"] and on_disk["machine"]["cores"] >= 1
    assert "| tiny |" in (tmp_path / "method.md").read_text()
    fast = {"subject_seconds": 1.0, "wall_seconds": 2.0, "stage_start_s": {}, "steps": 3,
            "windows_per_second": 4.0, "avd_l_mm_train_clips": None}
    assert "own clips n/a mm" in method_markdown({"fast_enroll": fast})
