"""The method / swap report re-renders the committed reports from their committed results."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from psfa.bench.method import write_report

DOCS = Path(__file__).resolve().parents[2] / "docs" / "benchmarks"


@pytest.mark.parametrize("results, report", [("swap/results.json", "swap/report.md"),
                                             ("speed/method/method.json", "speed/method/method.md")])
def test_committed_report_renders_unchanged(tmp_path, results, report):
    out = tmp_path / "report.md"
    write_report(json.loads((DOCS / results).read_text()), out)
    assert out.read_text() == (DOCS / report).read_text()
