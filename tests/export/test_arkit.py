"""ARKit-52 output: names, the procedural rig, the bounded solver and the JSON / CSV / GLB files (no shared data)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from psfa.cli import main
from psfa.errors import UserError
from psfa.export import write
from psfa.export.animation import Animation, AnimationError
from psfa.export.arkit import ArkitConfig, ArkitSolver, SolverConfig, build_basis, solve_animation
from psfa.export.arkit.formats import read_json, read_live_link_csv, timecode, write_live_link_csv
from psfa.export.arkit.mesh import boundary_loops, mirror_field, mirror_map
from psfa.export.arkit.names import ARKIT_NAMES, INDEX, LIVE_LINK_FACE_COLUMNS, live_link_face_name, mirror_permutation
from psfa.export.arkit.rig import ArkitBasis, RigConfig
from psfa.export.gltf import accessor_array, read_glb
from psfa.topology import Topology

REPO = Path(__file__).resolve().parents[2]
VALIDATOR = REPO / "tools" / "node_modules" / "gltf-validator"


@pytest.fixture(scope="module")
def basis(topology: Topology) -> ArkitBasis:
    return build_basis(topology)


@pytest.fixture(scope="module")
def solver(topology: Topology, basis: ArkitBasis) -> ArkitSolver:
    return ArkitSolver(basis, topology.regions["face"], topology.regions["lips"])


def _sparse_weights(num_frames: int, seed: int = 0, max_active: int = 5) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = np.zeros((num_frames, 52))
    usable = [k for k, n in enumerate(ARKIT_NAMES) if n != "tongueOut"]
    for t in range(num_frames):
        k = rng.choice(usable, size=rng.integers(1, max_active + 1), replace=False)
        w[t, k] = rng.uniform(0.1, 1.0, len(k))
    return w


def test_names_in_apple_order_and_live_link_face_columns() -> None:
    assert len(ARKIT_NAMES) == 52 == len(set(ARKIT_NAMES))
    assert ARKIT_NAMES[0] == "eyeBlinkLeft" and ARKIT_NAMES[17] == "jawOpen" and ARKIT_NAMES[-1] == "tongueOut"
    assert LIVE_LINK_FACE_COLUMNS[:2] == ("Timecode", "BlendShapeCount") and len(LIVE_LINK_FACE_COLUMNS) == 63
    shapes = LIVE_LINK_FACE_COLUMNS[2:54]
    assert sorted(shapes) == sorted(live_link_face_name(n) for n in ARKIT_NAMES)
    assert shapes.index("JawRight") < shapes.index("JawLeft") and shapes.index("MouthRight") < shapes.index("MouthLeft")
    assert LIVE_LINK_FACE_COLUMNS[54:57] == ("HeadYaw", "HeadPitch", "HeadRoll")
    perm = mirror_permutation()
    assert perm[INDEX["mouthSmileLeft"]] == INDEX["mouthSmileRight"] and perm[INDEX["jawOpen"]] == INDEX["jawOpen"]


def test_mesh_helpers(topology: Topology) -> None:
    loops = boundary_loops(topology.triangles)
    assert sorted(len(lp) for lp in loops) == [16, 16, 20, 36]  # eyes, mouth, rim
    mirror = mirror_map(topology.template)
    assert (mirror[mirror] == np.arange(topology.num_vertices)).all()
    assert mirror[topology.landmarks["mouth_left"]] == topology.landmarks["mouth_right"]


def test_rig_shapes(topology: Topology, basis: ArkitBasis) -> None:
    assert basis.shapes.shape == (52, topology.num_vertices, 3) and basis.shapes.dtype == np.float32
    norms = np.linalg.norm(basis.shapes, axis=-1).max(axis=1)
    assert norms[INDEX["tongueOut"]] == 0.0
    assert (np.delete(norms, INDEX["tongueOut"]) > 1.0).all()  # every other shape moves something
    mirror = mirror_map(topology.template)
    for k, name in enumerate(ARKIT_NAMES):  # right shapes are exact mirrors of left ones
        if name.endswith("Left"):
            right = INDEX[name[:-4] + "Right"]
            np.testing.assert_allclose(basis.shapes[right], mirror_field(basis.shapes[k], mirror), atol=1e-4)
    mark = topology.landmarks
    jaw = basis.shapes[INDEX["jawOpen"]]
    gap = topology.lip_gap(topology.template + jaw) - topology.lip_gap(topology.template)
    assert 20.0 < gap < 40.0  # a wide-open mouth at weight 1 (about 27 mm here)
    assert abs(jaw[mark["forehead"]]).max() < 1e-6 and abs(jaw[mark["nose_tip"]]).max() < 0.5
    assert jaw[mark["chin"], 1] < -20.0  # the chin goes down
    smile = basis.shapes[INDEX["mouthSmileLeft"]]
    assert smile[mark["mouth_left"], 1] > 5.0 and abs(smile[mark["mouth_right"]]).max() < 1.0
    blink = basis.shapes[INDEX["eyeBlinkLeft"]]
    assert abs(blink[topology.regions["eyes"]][topology.template[topology.regions["eyes"], 0] < 0]).max() < 1e-6
    # the rig follows a subject's proportions: built on a wider face, the jaw still opens the same
    wide = topology.template * np.array([1.1, 1.0, 1.0], np.float32)
    other = build_basis(topology, wide)
    gap2 = topology.lip_gap(wide + other.shapes[INDEX["jawOpen"]]) - topology.lip_gap(wide)
    assert abs(gap2 - gap) < 2.0
    with pytest.raises(ValueError):
        RigConfig(blink=0.0)


def test_solver_recovers_sparse_weights_of_its_own_basis(basis: ArkitBasis, solver: ArkitSolver) -> None:
    w = _sparse_weights(300)
    result = ArkitSolver(basis, config=SolverConfig(temporal=0.0, symmetry=0.0, sparsity=0.0)).solve(
        basis.displacements(w))
    assert result.converged
    assert np.abs(result.weights - w).mean() < 0.01
    assert result.residual_face_mm.mean() < 0.05
    # with the default priors (temporal on: these frames are independent, so a little worse)
    default = solver.solve(basis.displacements(w))
    assert np.abs(default.weights - w).mean() < 0.03
    assert default.weights.min() >= 0.0 and default.weights.max() <= 1.0
    assert (default.weights[:, INDEX["tongueOut"]] == 0).all()


def test_solver_bounds_smoothing_and_symmetry(basis: ArkitBasis) -> None:
    t = 200
    w = np.zeros((t, 52))
    w[:, INDEX["jawOpen"]] = 0.5 + 0.4 * np.sin(np.arange(t) / 6.0)
    w[:, INDEX["mouthSmileLeft"]] = 0.3
    w[:, INDEX["mouthSmileRight"]] = 0.3
    d = basis.displacements(w)
    over = ArkitSolver(basis).solve(d * 3.0)  # far beyond the range: clipped at 1, residual reported
    assert over.weights.max() <= 1.0 and over.weights[:, INDEX["jawOpen"]].max() == pytest.approx(1.0)
    assert over.residual_face_mm.mean() > 1.0
    rng = np.random.default_rng(1)
    noisy = d + rng.normal(0.0, 0.3, d.shape).astype(np.float32)
    rough = ArkitSolver(basis, config=SolverConfig(temporal=0.0)).solve(noisy).weights
    smooth = ArkitSolver(basis, config=SolverConfig(temporal=2.0)).solve(noisy).weights
    jitter = lambda x: np.abs(np.diff(x - w, axis=0)).mean()  # noqa: E731  (frame-to-frame noise)
    assert jitter(smooth) < 0.7 * jitter(rough)
    sym = ArkitSolver(basis, config=SolverConfig(symmetry=1.0)).solve(noisy).weights
    gap = lambda x: np.abs(x[:, INDEX["mouthSmileLeft"]] - x[:, INDEX["mouthSmileRight"]]).mean()  # noqa: E731
    assert gap(sym) <= gap(rough) + 1e-6
    with pytest.raises(UserError):
        ArkitSolver(basis).solve(np.zeros((3, 10, 3)))
    with pytest.raises(ValueError):
        SolverConfig(relaxation=2.5)


def test_solve_animation_and_files(topology: Topology, jaw_animation: Animation, tmp_path: Path) -> None:
    track = solve_animation(jaw_animation)
    assert track.weights.shape == (jaw_animation.num_frames, 52)
    jaw = track.weights[:, INDEX["jawOpen"]]
    assert np.corrcoef(jaw, topology.lip_gap(jaw_animation.vertices()))[0, 1] > 0.95
    paths = write(jaw_animation, "arkit", tmp_path / "face.json")
    assert [p.name for p in paths] == ["face.json", "face.csv", "face.glb", "face.wav"]
    weights, fps = read_json(paths[0])
    doc = json.loads(paths[0].read_text())
    assert doc["names"] == list(ARKIT_NAMES) and doc["frames"] == jaw_animation.num_frames and fps == 25.0
    assert doc["fit"]["residual_face_mm_mean"] < 1.0 and len(doc["residual_mm"]["lips"]) == jaw_animation.num_frames
    np.testing.assert_allclose(weights, track.weights, atol=1e-4)
    csv_w = read_live_link_csv(paths[1])
    np.testing.assert_allclose(csv_w, track.weights, atol=1e-5)
    lines = paths[1].read_text().splitlines()
    assert lines[0].split(",") == list(LIVE_LINK_FACE_COLUMNS)
    first = lines[1].split(",")
    assert first[0] == "00:00:00:00.000" and first[1] == "61" and first[-9:] == ["0"] * 9
    assert lines[26].split(",")[0] == "00:00:01:00.000"  # frame 25 at 25 fps
    glb_doc, blob = read_glb(paths[2])
    mesh = glb_doc["meshes"][0]
    assert mesh["extras"]["targetNames"] == list(ARKIT_NAMES) and len(mesh["primitives"][0]["targets"]) == 52
    sampler = glb_doc["animations"][0]["samplers"][0]
    played = accessor_array(glb_doc, blob, sampler["output"]).reshape(-1, 52)
    np.testing.assert_allclose(played[:-1], track.weights, atol=1e-6)
    assert glb_doc["asset"]["extras"]["arkit"]["basis"] == track.basis.version


def test_timecode() -> None:
    assert timecode(0, 25.0) == "00:00:00:00.000"
    assert timecode(24, 25.0) == "00:00:00:24.000"
    assert timecode(25 * 3661 + 7, 25.0) == "01:01:01:07.000"
    assert timecode(1, 50.0) == "00:00:00:01.000"
    with pytest.raises(AnimationError):
        write_live_link_csv(np.zeros((3, 51)), 25.0, Path("unused.csv"))


def test_arkit_glb_passes_the_khronos_validator(jaw_animation: Animation, tmp_path: Path) -> None:
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip("gltf-validator not installed (make test runs `npm install` in tools/)")
    paths = write(jaw_animation, "arkit", tmp_path / "a.json", config=ArkitConfig(files=("glb",), audio=False))
    assert paths == [tmp_path / "a.glb"]
    out = subprocess.run([node, str(REPO / "tests" / "export" / "validate_gltf.js"), str(VALIDATOR), str(paths[0])],
                         capture_output=True, text=True, timeout=60, check=True)
    report = json.loads(out.stdout)
    assert report["numErrors"] == 0 and report["numWarnings"] == 0, report["messages"]


def test_cli_export_arkit(jaw_animation: Animation, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    assert main(["export", str(src), "-o", str(tmp_path / "w.json"), "--format", "arkit", "--arkit-files",
                 "json,csv", "--arkit-smoothing", "0"]) == 0
    assert (tmp_path / "w.json").is_file() and (tmp_path / "w.csv").is_file() and not (tmp_path / "w.glb").exists()
    assert "w.csv" in capsys.readouterr().out
    assert main(["export", str(src), "-o", str(tmp_path / "w.json"), "--format", "arkit", "--arkit-files",
                 "gif"]) == 2
    assert "files must be among" in capsys.readouterr().err
