"""The ARKit rig and solver measured on the reference ARKit face of the shared test data (never copied).

Round trip: random sparse ARKit weights -> the reference face's blendshapes -> our topology (the
correspondence of :mod:`psfa.export.arkit.reference`) -> our solver -> weights. Real clip: a tracked
video solved to weights (jawOpen against the lip gap, mesh -> weights -> mesh residual), and those
weights sent through the reference face and solved again.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from psfa.bench.arkit import clip_figures, sparse_weights, weight_errors
from psfa.export.arkit import ArkitSolver, SolverConfig, build_basis
from psfa.export.arkit.names import ARKIT_NAMES, INDEX
from psfa.export.arkit.reference import ReferenceFaceError, correspondence, load_reference_face
from psfa.topology import Topology

pytestmark = pytest.mark.shared_data


@pytest.fixture(scope="module")
def face(shared_data: Path):
    folder = shared_data / "meshes" / "arkit52"
    if not folder.is_dir():
        pytest.skip(f"reference ARKit face not found at {folder}")
    return load_reference_face(folder)


@pytest.fixture(scope="module")
def reference_on_topology(face, topology: Topology) -> np.ndarray:
    """``(52, N, 3)`` the reference face's shapes on our template."""
    cor = correspondence(face, topology)
    assert cor.fit_mm < 1.0 and 0.8 < cor.scale < 1.2
    return cor.map_displacements(face.dense_shapes())


def test_reference_face_loads(face, tmp_path: Path) -> None:
    assert face.neutral.shape == (1220, 3) and face.triangles.shape == (2304, 3)
    assert len(face.names) == 51 and "tongueOut" not in face.names  # the reference has no tongue shape
    assert 120.0 < np.ptp(face.neutral[:, 0]) < 180.0  # metres converted to mm
    assert face.landmarks is not None and len(face.landmarks) == 68
    w = np.zeros((1, 52))
    w[0, INDEX["jawOpen"]] = 1.0
    assert np.abs(face.vertices(w)[0] - face.neutral).max() > 20.0
    with pytest.raises(ReferenceFaceError):
        load_reference_face(tmp_path)


def test_correspondence_maps_openings(face, topology: Topology, reference_on_topology: np.ndarray) -> None:
    # jawOpen of the reference opens our lips by about what it opens its own
    ref_gap = topology.lip_gap(topology.template + reference_on_topology[INDEX["jawOpen"]]) - topology.lip_gap(
        topology.template)
    assert 20.0 < ref_gap < 40.0
    blink = reference_on_topology[INDEX["eyeBlinkLeft"]]
    eyes = topology.regions["eyes"]
    left = eyes[topology.template[eyes, 0] > 0]
    assert blink[left, 1].min() < -3.0 and np.abs(blink[eyes[topology.template[eyes, 0] < 0]]).max() < 0.5


def test_round_trip_random_sparse_weights(topology: Topology, reference_on_topology: np.ndarray) -> None:
    basis = build_basis(topology)
    solver = ArkitSolver(basis, topology.regions["face"], topology.regions["lips"], SolverConfig(temporal=0.0))
    maes = []
    for seed in (0, 1):
        w = sparse_weights(300, seed)
        r = solver.solve(np.einsum("tk,knc->tnc", w, reference_on_topology))
        e = weight_errors(r.weights, w)
        maes.append(e["mae"])
        assert e["per_shape"]["jawOpen"] < 0.05
    assert float(np.mean(maes)) <= 0.05, maes  # issue 17's target; measured 0.035 (docs/benchmarks/arkit.md)


def test_round_trip_through_our_rig_is_exact_enough(topology: Topology) -> None:
    """Sanity of the measurement itself: our own shapes come back almost exactly."""
    basis = build_basis(topology)
    w = sparse_weights(200, 3)
    r = ArkitSolver(basis, config=SolverConfig(temporal=0.0, symmetry=0.0, sparsity=0.0, shape_costs=())).solve(
        basis.displacements(w))
    assert weight_errors(r.weights, w)["mae"] < 0.01


@pytest.mark.slow
def test_real_clip(face, topology: Topology, shared_data: Path) -> None:
    """v_swalwell_01 (held out from the choice of the solver's priors), tracked whole."""
    from psfa.tracking import TrackConfig, track

    rec = track(shared_data / "videos" / "v_swalwell_01.mp4", config=TrackConfig(min_seconds=1.0))
    figures = clip_figures(rec, topology, face, bilabial=False)
    assert figures["jawopen_lip_gap_correlation"] >= 0.9, figures
    assert figures["residual_lips_mm"] < figures["motion_lips_mm"]  # the weights explain most lip motion
    assert figures["residual_face_mm"] < 1.5
    assert figures["round_trip_via_reference"]["jawopen_mae"] < 0.05, figures
    assert all(n in ARKIT_NAMES for n in figures["mean_weights_top"])
