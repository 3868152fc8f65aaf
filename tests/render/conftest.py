"""Fixtures for the render tests: synthetic jaw motion on the real default topology, EGL check."""

from __future__ import annotations

import pytest

from psfa.export.animation import Animation
from psfa.export.synthetic import jaw_open, syllable_openings, tone
from psfa.topology import Topology, get_topology


@pytest.fixture(scope="session")
def topology() -> Topology:
    return get_topology()


@pytest.fixture(scope="session")
def egl() -> None:
    """Skip with the fix when this machine cannot render offscreen (CI and dev machines can)."""
    from psfa.render.gl import EglContext, RenderUnavailable

    try:
        EglContext().delete()
    except RenderUnavailable as exc:
        pytest.skip(str(exc))


@pytest.fixture(scope="session")
def jaw_animation(topology: Topology) -> Animation:
    """2 s at 25 fps: closed for 0.4 s, then syllable-like jaw opening; a tone starting at 0.4 s."""
    frames = 50
    opening = syllable_openings(frames, max_mm=12.0)
    opening[:10] = 0.0
    disp = jaw_open(topology, opening)
    return Animation.from_topology(disp, topology, audio=tone(frames / 25.0, start=0.4), sample_rate=16000)
