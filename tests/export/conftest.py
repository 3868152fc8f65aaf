"""Fixtures for the export tests: synthetic jaw motion on the real default topology."""

from __future__ import annotations

import pytest

from psfa.export.animation import Animation
from psfa.export.synthetic import jaw_open, syllable_openings, tone
from psfa.topology import Topology, get_topology


@pytest.fixture(scope="session")
def topology() -> Topology:
    return get_topology()


@pytest.fixture(scope="session")
def jaw_animation(topology: Topology) -> Animation:
    """2 s of syllable-like jaw opening at 25 fps with a matching 16 kHz tone."""
    frames = 50
    disp = jaw_open(topology, syllable_openings(frames, max_mm=12.0))
    return Animation.from_topology(disp, topology, audio=tone(frames / 25.0), sample_rate=16000, fps=25.0)
