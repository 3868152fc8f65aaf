"""The numpy fallback rasteriser agrees with the EGL renderer and is used when EGL is missing."""

from __future__ import annotations

import logging
from pathlib import Path

import av
import numpy as np
import pytest

from psfa.export.animation import Animation
from psfa.export.synthetic import jaw_open
from psfa.render import gl
from psfa.render.scene import FaceRenderer, RenderConfig
from psfa.render.software import SoftwareFaceRenderer
from psfa.render.video import VideoConfig, render_mp4
from psfa.topology import Topology


def test_matches_egl(topology: Topology, egl: None) -> None:
    cfg = RenderConfig(size=192, antialias="none")
    v = topology.template + jaw_open(topology, np.array([8.0]))[0]
    with FaceRenderer(topology.template, topology.triangles, cfg) as r:
        ref, ref_wire = r.shaded(v).astype(np.int16), r.shaded(v, wireframe=True).astype(np.int16)
    sw = SoftwareFaceRenderer(topology.template, topology.triangles, cfg)
    img, wire = sw.shaded(v).astype(np.int16), sw.shaded(v, wireframe=True).astype(np.int16)
    assert (np.abs(img - ref).max(axis=2) > 40).mean() < 0.01  # same silhouette, holes and framing
    assert np.abs(img - ref).mean() < 2.0  # same lighting (per vertex instead of per pixel)
    assert abs(np.abs(wire - img).mean() - np.abs(ref_wire - ref).mean()) < 3.0
    col = sw.colored(v, np.tile([[1.0, 0.0, 0.0]], (topology.num_vertices, 1)))
    assert (col[96, 96] == [255, 0, 0]).all()


def test_render_falls_back_without_egl(jaw_animation: Animation, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                       caplog: pytest.LogCaptureFixture) -> None:
    def missing() -> None:
        raise gl.RenderUnavailable(f"offscreen rendering needs EGL: apt-get install {gl.EGL_PACKAGES}")

    monkeypatch.setattr(gl, "check_egl_library", missing)
    short = Animation(jaw_animation.displacements[8:14], jaw_animation.identity, jaw_animation.triangles)
    with caplog.at_level(logging.WARNING):
        out = render_mp4(short, tmp_path / "sw.mp4", size=96)
    assert "numpy rasteriser" in caplog.text and "libegl1" in caplog.text
    with av.open(str(out)) as c:
        assert len(list(c.decode(video=0))) == 6
    with pytest.raises(gl.RenderUnavailable):
        render_mp4(short, tmp_path / "egl.mp4", size=96, config=VideoConfig(backend="egl"))
