"""Fixtures for tracking tests: tracked real clips, cached per session."""

from __future__ import annotations

from pathlib import Path

import pytest

from psfa.tracking import TrackConfig, track


@pytest.fixture(scope="session")
def ted_recording(shared_data: Path):
    """v_tedlieu_01.mp4 tracked whole (60 s, about 10 s of CPU)."""
    return track(shared_data / "videos" / "v_tedlieu_01.mp4")


@pytest.fixture(scope="session")
def aoc_pair(shared_data: Path):
    """The same AOC speech in two crops (8 s at 512 px and 5 s at 590 px)."""
    cfg = TrackConfig(min_seconds=1.0)
    return (track(shared_data / "videos" / "v_aoc_01.mp4", config=cfg),
            track(shared_data / "videos" / "v_aoc_01_widecrop.mp4", config=cfg))
