"""GLB (Khronos validator, duration, morph reconstruction) and OBJ/PLY zip exports."""

from __future__ import annotations

import json
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh

from psfa.export import write
from psfa.export.animation import Animation
from psfa.export.gltf import GlbConfig, accessor_array, read_glb
from psfa.export.morph import morph_basis

REPO = Path(__file__).resolve().parents[2]
VALIDATOR = REPO / "tools" / "node_modules" / "gltf-validator"


@pytest.fixture(scope="module")
def noisy_animation(jaw_animation: Animation) -> Animation:
    """Jaw motion plus small per-vertex noise, so the sequence has more rank than the targets."""
    rng = np.random.default_rng(0)
    d = jaw_animation.displacements + rng.normal(0, 0.05, jaw_animation.displacements.shape).astype(np.float32)
    return Animation(d, jaw_animation.identity, jaw_animation.triangles, audio=jaw_animation.audio)


def _validate(path: Path) -> dict:
    node = shutil.which("node")
    if node is None or not VALIDATOR.is_dir():
        pytest.skip("gltf-validator not installed (make test runs `npm install` in tools/)")
    out = subprocess.run([node, str(REPO / "tests" / "export" / "validate_gltf.js"), str(VALIDATOR), str(path)],
                         capture_output=True, text=True, timeout=60, check=True)
    return json.loads(out.stdout)


def test_glb_is_valid_and_reconstructs(noisy_animation: Animation, tmp_path: Path) -> None:
    anim = noisy_animation
    paths = write(anim, "glb", tmp_path / "face.glb", config=GlbConfig(num_targets=20))
    assert paths == [tmp_path / "face.glb", tmp_path / "face.wav"]
    report = _validate(paths[0])
    assert report["numErrors"] == 0, report["messages"]
    assert report["numWarnings"] == 0, report["messages"]

    doc, blob = read_glb(paths[0])
    mesh = doc["meshes"][0]
    prim = mesh["primitives"][0]
    assert len(prim["targets"]) == 20 and len(mesh["extras"]["targetNames"]) == 20
    sampler = doc["animations"][0]["samplers"][0]
    times = accessor_array(doc, blob, sampler["input"])
    assert times[-1] == pytest.approx(anim.num_frames / anim.fps)  # lasts as long as the sequence
    assert doc["animations"][0]["channels"][0]["target"]["path"] == "weights"
    weights = accessor_array(doc, blob, sampler["output"]).reshape(len(times), 20)[: anim.num_frames]

    base = accessor_array(doc, blob, prim["attributes"]["POSITION"]) * 1000.0
    targets = np.stack([accessor_array(doc, blob, t["POSITION"]) for t in prim["targets"]]) * 1000.0
    frames = base + np.einsum("tk,knc->tnc", weights, targets)
    err = np.linalg.norm(frames - anim.vertices(), axis=-1)
    extras = doc["asset"]["extras"]
    assert extras["audio"] == "face.wav" and extras["fps"] == 25.0
    # the reconstruction error is the reported PCA truncation error (float32 rounding aside)
    assert err.mean() == pytest.approx(extras["pca_error_mean_mm"], rel=1e-2, abs=1e-4)
    assert err.max() <= extras["pca_error_max_mm"] + 1e-3
    assert 0 < err.mean() < 0.1  # truncation loses only part of the 0.05 mm noise
    np.testing.assert_allclose(base, anim.identity, atol=1e-4)  # all-zero weights: the identity


def test_full_rank_basis_is_exact(jaw_animation: Animation) -> None:
    basis = morph_basis(jaw_animation.displacements, num_targets=50)
    # the synthetic jaw has few degrees of freedom: a handful of targets reproduce it
    assert basis.num_targets <= 50 and basis.error_max < 1e-3
    np.testing.assert_allclose(basis.reconstruct(), jaw_animation.displacements, atol=1e-3)
    assert np.abs(basis.weights).max() <= 1.0 + 1e-6


@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_mesh_sequence_zip(jaw_animation: Animation, tmp_path: Path, fmt: str) -> None:
    short = Animation(jaw_animation.displacements[::5], jaw_animation.identity, jaw_animation.triangles)
    (out,) = write(short, fmt, tmp_path / f"seq_{fmt}.zip")
    with zipfile.ZipFile(out) as z:
        names = z.namelist()
        assert len(names) == short.num_frames and all(n.endswith(f".{fmt}") for n in names)
        for t in (0, short.num_frames - 1):
            mesh = trimesh.load(trimesh.util.wrap_as_stream(z.read(names[t])), file_type=fmt, process=False)
            assert mesh.vertices.shape == (short.num_vertices, 3)
            np.testing.assert_array_equal(mesh.faces, short.triangles)
            np.testing.assert_allclose(mesh.vertices, short.vertices(t), atol=1e-3)


def test_glb_with_given_targets(noisy_animation: Animation, tmp_path: Path) -> None:
    """A fixed basis (here: the PCA of the clean jaw motion) instead of the sequence's own PCA."""
    basis = morph_basis(noisy_animation.displacements, 5).targets
    names = [f"expr{k}" for k in range(5)]
    (out, _) = write(noisy_animation, "glb", tmp_path / "given.glb", targets=basis, target_names=names)
    assert _validate(out)["numErrors"] == 0
    doc, _ = read_glb(out)
    assert doc["meshes"][0]["extras"]["targetNames"] == names
    assert doc["asset"]["extras"]["morph_basis"].startswith("given targets")
    assert doc["asset"]["extras"]["pca_error_mean_mm"] > 0
