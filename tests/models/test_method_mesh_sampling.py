"""The in-house mesh hierarchy: sizes, transforms, spirals."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.models.mesh_sampling import build_hierarchy, quadric_decimate, spiral_indices


@pytest.fixture(scope="module")
def hierarchy(topology):
    return build_hierarchy(topology.template, topology.triangles, (4, 4, 4), 12)


def test_downsampling_by_four_per_level(hierarchy):
    sizes = [lvl.num_vertices for lvl in hierarchy.levels]
    assert sizes == [468, 117, 30, 8]


def test_down_is_selection_and_up_interpolates(hierarchy):
    for k in range(3):
        d = hierarchy.down_matrix(k)
        u = hierarchy.up_matrix(k)
        assert np.all(d.sum(axis=1) == 1) and set(np.unique(d)) <= {0.0, 1.0}
        np.testing.assert_allclose(u.sum(axis=1), 1.0, atol=1e-5)
        assert (u >= -1e-6).all()
        # kept vertices come back exactly after down then up
        fine = hierarchy.levels[k].vertices.astype(np.float64)
        back = u @ (d @ fine)
        keep = hierarchy.down[k]
        np.testing.assert_allclose(back[keep], fine[keep], atol=1e-4)
        # other vertices land near where they were (coarse surface), not at the origin
        err = np.linalg.norm(back - fine, axis=1)
        assert np.median(err) < 0.25 * np.ptp(fine, axis=0).max()


def test_spirals_start_at_vertex_then_one_ring(topology, hierarchy):
    sp = hierarchy.levels[0].spirals
    assert sp.shape == (468, 12)
    assert (sp[:, 0] == np.arange(468)).all()
    edges = {tuple(e) for e in topology.edges()}
    v = 13  # upper inner lip
    ring = {b for a, b in edges if a == v} | {a for a, b in edges if b == v}
    assert set(sp[v, 1:1 + len(ring)]) == ring


def test_spirals_on_tiny_mesh_repeat_cyclically():
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    sp = spiral_indices(verts, np.array([[0, 1, 2]]), 7)
    assert sp.shape == (3, 7) and (sp[:, 0] == np.arange(3)).all()
    assert set(sp[0]) == {0, 1, 2}


def test_decimation_keeps_requested_count(topology):
    keep, tris, edges = quadric_decimate(topology.template, topology.triangles, 100)
    assert len(keep) == 100 and len(np.unique(keep)) == 100
    assert tris.max() < 100 and edges.max() < 100
