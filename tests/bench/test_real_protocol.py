"""The real-clip protocol's persons come from psfa/bench/data/real_protocol.json, not from code."""

from __future__ import annotations

import json

from psfa.bench.real import REAL_PROTOCOL, shared_data_persons


def test_persons_are_read_from_the_manifest_and_missing_clips_are_noted(tmp_path) -> None:
    (tmp_path / "videos").mkdir()
    for name in ("a.mp4", "b.mp4"):
        (tmp_path / "videos" / name).write_bytes(b"x")
    spec = {"persons": [{"name": "Person A", "train": ["videos/a.mp4@0-40"], "val": ["videos/b.mp4"]},
                        {"name": "Person C", "train": ["videos/c.mp4"], "val": ["videos/b.mp4"]}]}
    (tmp_path / "p.json").write_text(json.dumps(spec))
    persons, notes = shared_data_persons(tmp_path, tmp_path / "p.json")
    assert [p.name for p in persons] == ["Person A"] and persons[0].train[0].path == tmp_path / "videos" / "a.mp4"
    assert persons[0].train[0].end_s == 40.0 and notes == [f"Person C: skipped, c.mp4 not found in {tmp_path}"]


def test_the_shipped_manifest_names_three_persons_with_other_clips_to_validate_on() -> None:
    spec = json.loads(REAL_PROTOCOL.read_text())
    assert [p["name"] for p in spec["persons"]] == ["Ted Lieu", "Andrew Ng", "Robert Downey Jr."]
    assert all(p["train"] != p["val"] for p in spec["persons"])
