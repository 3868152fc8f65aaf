"""Vertex normals (psfa.geometry) against normals computed by hand."""

from __future__ import annotations

import numpy as np

from psfa.geometry import vertex_normals

#: The unit tetrahedron, every face wound outward (right hand): (0, 2, 1) in z = 0, (0, 1, 3) in y = 0,
#: (0, 3, 2) in x = 0 (cross products of length 1 = twice the area), and (1, 2, 3) with cross product
#: (-1, 1, 0) x (-1, 0, 1) = (1, 1, 1) (length sqrt 3).
TETRA = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_unit_tetrahedron() -> None:
    # vertex 0: (0, 0, -1) + (0, -1, 0) + (-1, 0, 0); vertex 1: (0, 0, -1) + (0, -1, 0) + (1, 1, 1) = (1, 0, 0);
    # likewise vertex 2 -> (0, 1, 0) and vertex 3 -> (0, 0, 1): the slanted face counts sqrt 3 times
    # (area weighting), so its unit normal alone would not cancel the others
    expected = np.array([-np.ones(3) / np.sqrt(3), [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    out = vertex_normals(TETRA, TETRA_FACES)
    assert out.shape == (4, 3) and out.dtype == np.float64
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_flat_grid_faces_the_side_of_its_winding() -> None:
    xs, ys = np.meshgrid(np.arange(4.0), np.arange(3.0))
    grid = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1).astype(np.float32)  # (12, 3) in z = 0
    quads = [(r * 4 + c, r * 4 + c + 1, (r + 1) * 4 + c + 1, (r + 1) * 4 + c) for r in range(2) for c in range(3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])  # counter-clockwise seen from +z
    np.testing.assert_allclose(vertex_normals(grid, tris), np.tile([0.0, 0.0, 1.0], (12, 1)), atol=1e-12)
    np.testing.assert_allclose(vertex_normals(grid, tris[:, ::-1]), np.tile([0.0, 0.0, -1.0], (12, 1)), atol=1e-12)


def test_area_weighting_at_a_shared_vertex() -> None:
    # at vertex 0: (2, 0, 0) x (0, 2, 0) = (0, 0, 4) and (0, 1, 0) x (0, 0, 1) = (1, 0, 0)
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    out = vertex_normals(v, np.array([[0, 1, 2], [0, 3, 4]]))
    np.testing.assert_allclose(out[0], np.array([1.0, 0.0, 4.0]) / np.sqrt(17.0), atol=1e-12)
    np.testing.assert_allclose(out[1], [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(out[3], [1.0, 0.0, 0.0], atol=1e-12)


def test_a_vertex_of_no_triangle_gets_plus_z() -> None:
    v = np.vstack([TETRA, [[5.0, 5.0, 5.0]]])
    out = vertex_normals(v, TETRA_FACES)
    np.testing.assert_array_equal(out[4], [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(vertex_normals(TETRA, np.zeros((0, 3), np.int64)), np.tile([0.0, 0.0, 1.0], (4, 1)))
