"""The face renderer: deterministic, mouth pixels follow the jaw, wireframe and colour modes."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.export.synthetic import jaw_open
from psfa.render.scene import FaceRenderer, RenderConfig, camera_matrices
from psfa.topology import Topology

SIZE = 256


def _pixels(points: np.ndarray, identity: np.ndarray, config: RenderConfig) -> np.ndarray:
    """Project ``(K, 3)`` mm points to ``(K, 2)`` integer (row, col) pixels of the renderer's frames."""
    mvp, _ = camera_matrices(identity.astype(np.float64), config)
    h = np.c_[points, np.ones(len(points))] @ mvp.T
    ndc = h[:, :2] / h[:, 3:]
    col = (ndc[:, 0] + 1) / 2 * config.size
    row = (ndc[:, 1] + 1) / 2 * config.size  # the projection already flips y (top row first)
    return np.stack([row, col], axis=1).astype(int)


def _box(centre: np.ndarray, half: int) -> tuple[slice, slice]:
    r, c = centre
    return slice(r - half, r + half), slice(c - half, c + half)


@pytest.fixture(scope="module")
def renderer(topology: Topology, egl: None):
    with FaceRenderer(topology.template, topology.triangles, RenderConfig(size=SIZE)) as r:
        yield r


def test_frames_are_deterministic_and_still_for_zero_motion(renderer: FaceRenderer, topology: Topology) -> None:
    a = renderer.shaded(topology.template)
    b = renderer.shaded(topology.template + np.zeros_like(topology.template))
    assert a.shape == (SIZE, SIZE, 3) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    # the face is drawn: the centre differs from the background colour
    bg = (np.array(renderer.config.background) * 255).round()
    assert np.abs(a[SIZE // 2, SIZE // 2].astype(float) - bg).max() > 40
    assert np.abs(a[2, 2].astype(float) - bg).max() <= 1


def test_mouth_pixels_change_when_jaw_opens(renderer: FaceRenderer, topology: Topology) -> None:
    closed = renderer.shaded(topology.template).astype(np.int16)
    opened = renderer.shaded(topology.template + jaw_open(topology, np.array([10.0]))[0]).astype(np.int16)
    marks = topology.landmarks
    t = topology.template
    px = _pixels(t[[marks["lower_lip_inner"], marks["forehead"]]] + [[0, -4.0, 0], [0, -12.0, 0]], t,
                 renderer.config)
    mouth, forehead = _box(px[0], 6), _box(px[1], 6)
    assert np.abs(opened[mouth] - closed[mouth]).mean() > 20  # the lip moved away: background shows
    assert np.abs(opened[forehead] - closed[forehead]).max() == 0


def test_wireframe_draws_edges(renderer: FaceRenderer, topology: Topology) -> None:
    plain = renderer.shaded(topology.template).astype(np.int16)
    wire = renderer.shaded(topology.template, wireframe=True).astype(np.int16)
    changed = (np.abs(wire - plain).max(axis=2) > 30).mean()
    assert 0.03 < changed < 0.6  # lines, not a filled surface


def test_colored_is_unlit(renderer: FaceRenderer, topology: Topology) -> None:
    colors = np.tile([[0.0, 1.0, 0.0]], (topology.num_vertices, 1))
    img = renderer.colored(topology.template, colors)
    centre = img[SIZE // 2 - 10:SIZE // 2 + 10, SIZE // 2 - 10:SIZE // 2 + 10].reshape(-1, 3)
    assert (centre == [0, 255, 0]).all()


def test_bad_render_config() -> None:
    with pytest.raises(ValueError, match="even"):
        RenderConfig(size=255)
    with pytest.raises(ValueError, match="antialias"):
        RenderConfig(antialias="ssaa")


def test_missing_egl_names_the_packages(monkeypatch: pytest.MonkeyPatch) -> None:
    import ctypes

    from psfa.render import gl

    def no_lib(name: str, *a: object, **k: object) -> None:
        raise OSError(f"{name}: cannot open shared object file")

    monkeypatch.setattr(ctypes, "CDLL", no_lib)
    with pytest.raises(gl.RenderUnavailable, match="apt-get install libegl1 libgl1 libgl1-mesa-dri"):
        gl.check_egl_library()
