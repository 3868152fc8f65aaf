"""The benchmarks' clip lists (psfa/bench/data/clips.json) name videos that the shared data holds, and the
ARKit bench reads its clips and tuning clips from there."""

from __future__ import annotations

from psfa.bench.arkit import DEFAULT_CLIPS, TUNING_CLIPS
from psfa.bench.config import bench_clips


def _names(value) -> list[str]:
    if isinstance(value, str):
        return [value] if value.endswith(".mp4") else []
    if isinstance(value, list):
        return [n for v in value for n in _names(v)]
    if isinstance(value, dict):
        return [n for v in value.values() for n in _names(v)]
    return []


def test_every_listed_clip_is_in_the_shared_data(shared_data) -> None:
    names = _names(bench_clips("arkit")) + _names(bench_clips("tracking"))
    assert len(names) >= 10
    missing = [n for n in names if not (shared_data / "videos" / n).is_file()]
    assert missing == []


def test_the_arkit_bench_uses_the_manifest() -> None:
    assert DEFAULT_CLIPS[:2] == TUNING_CLIPS == ("v_tedlieu_01", "v_andrewng_01")
    assert len(DEFAULT_CLIPS) == len(bench_clips("arkit")["clips"]) and set(TUNING_CLIPS) <= set(DEFAULT_CLIPS)
