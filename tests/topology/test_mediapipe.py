"""The default topology is a valid mesh with sane regions and a template in millimetres."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from psfa.topology import DEFAULT_TOPOLOGY, Topology, TopologyError, get_topology
from psfa.topology import mediapipe as mpt


@pytest.fixture(scope="module")
def topo() -> Topology:
    return get_topology()


def _boundary_loops(triangles: np.ndarray) -> list[list[int]]:
    directed = Counter()
    for a, b, c in triangles:
        for e in ((a, b), (b, c), (c, a)):
            directed[e] += 1
    boundary = {(a, b) for (a, b) in directed if (b, a) not in directed}
    nxt = dict(boundary)
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(loop)
    return loops


def test_counts(topo: Topology) -> None:
    assert topo.name == DEFAULT_TOPOLOGY
    assert topo.num_vertices == 468
    assert topo.triangles.shape == (852, 3)
    assert len(np.unique(topo.triangles)) == 468  # every vertex used


def test_manifold_and_consistent_winding(topo: Topology) -> None:
    directed = Counter()
    for a, b, c in topo.triangles:
        for e in ((a, b), (b, c), (c, a)):
            directed[e] += 1
    assert max(directed.values()) == 1, "a directed edge repeats: winding is inconsistent"
    undirected = Counter(tuple(sorted(e)) for e in directed.elements())
    assert max(undirected.values()) <= 2, "an edge is shared by more than two triangles"


def test_no_degenerate_triangles(topo: Topology) -> None:
    t = topo.triangles
    assert np.all((t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2]))
    v = topo.template[t]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    assert area.min() > 1e-3  # mm^2


def test_faces_point_to_camera(topo: Topology) -> None:
    v = topo.template[topo.triangles]
    nz = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 2]
    assert (nz > 0).mean() > 0.9


def test_boundary_loops_are_outline_eyes_and_mouth(topo: Topology) -> None:
    loops = _boundary_loops(topo.triangles)
    assert len(loops) == 4
    sets = [set(loop) for loop in loops]
    oval = set(topo.regions["oval"].tolist())
    inner = set(mpt.LIPS_INNER)
    left_eye = set(mpt.region_vertices("LEFT_EYE").tolist())
    right_eye = set(mpt.region_vertices("RIGHT_EYE").tolist())
    for expected in (oval, inner, left_eye, right_eye):
        assert any(s == expected for s in sets), f"no boundary loop equals {sorted(expected)[:5]}..."


def test_regions(topo: Topology) -> None:
    r = topo.regions
    for name, idx in r.items():
        assert idx.size > 0 and idx.min() >= 0 and idx.max() < 468, name
        assert np.all(np.diff(idx) > 0), f"{name} not sorted unique"
    assert set(r["lips_outer"]) <= set(r["lips"]) and set(r["lips_inner"]) <= set(r["lips"])
    assert not set(r["eyes"]) & set(r["face"])
    assert not set(r["stable"]) & set(r["lips"])
    assert not set(r["stable"]) & set(r["eyes"])
    assert len(r["stable"]) >= 20
    assert 40 <= len(r["lips"]) <= 120
    # stable vertices lie above the mouth
    assert topo.template[r["stable"], 1].min() > topo.template[r["lips"], 1].max()


def test_lip_pairs_are_partners(topo: Topology) -> None:
    t = topo.template
    up, lo = topo.lip_pairs[:, 0], topo.lip_pairs[:, 1]
    assert np.all(np.abs(t[up, 0] - t[lo, 0]) < 2.0), "partners not close in x"
    assert np.all(t[up, 1] >= t[lo, 1]), "upper vertex not above lower"
    assert set(up) | set(lo) <= set(mpt.LIPS_INNER)
    assert np.all(np.diff(t[up, 0]) > 0), "pairs not ordered along the mouth"


def test_template_in_millimetres(topo: Topology) -> None:
    t = topo.template
    ipd_outer = np.linalg.norm(t[33] - t[263])  # outer canthi: adults ~ 80-100 mm
    face_width = np.linalg.norm(t[234] - t[454])  # bizygomatic-ish: ~ 115-160 mm
    face_height = np.linalg.norm(t[10] - t[152])  # forehead top to chin: ~ 140-200 mm
    assert 80 <= ipd_outer <= 100
    assert 115 <= face_width <= 160
    assert 140 <= face_height <= 200
    assert 0.0 <= topo.lip_gap(t) <= 2.0, "neutral template mouth should be (nearly) closed"
    # x to the subject's left, y up, z to the camera
    assert t[263, 0] > t[33, 0] and t[10, 1] > t[152, 1] and t[1, 2] > t[234, 2]


def test_shape_check_and_roundtrip(topo: Topology, tmp_path) -> None:
    with pytest.raises(TopologyError, match="468"):
        topo.check_vertices(np.zeros((10, 5023, 3)), "displacements")
    topo.check_vertices(np.zeros((3, 468, 3)))
    topo.save(tmp_path / "t.npz")
    back = get_topology(str(tmp_path / "t.npz"))
    assert np.array_equal(back.template, topo.template) and np.array_equal(back.triangles, topo.triangles)
    assert back.regions.keys() == topo.regions.keys()
    with pytest.raises(TopologyError, match="unknown topology"):
        get_topology("flame")
