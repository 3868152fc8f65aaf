"""``psfa export``."""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from psfa.cli import main
from psfa.export.animation import Animation
from psfa.export.gltf import read_glb


def test_export_glb_and_ply(jaw_animation: Animation, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    assert main(["export", str(src), "-o", str(tmp_path / "out.glb"), "--targets", "8"]) == 0
    doc, _ = read_glb(tmp_path / "out.glb")
    assert len(doc["meshes"][0]["primitives"][0]["targets"]) <= 8
    assert (tmp_path / "out.wav").is_file()
    assert main(["export", str(src), "-o", str(tmp_path / "seq.zip"), "--format", "ply"]) == 0
    with zipfile.ZipFile(tmp_path / "seq.zip") as z:
        assert len(z.namelist()) == jaw_animation.num_frames
    assert "out.glb" in capsys.readouterr().out


def test_export_errors(jaw_animation: Animation, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    assert main(["export", str(src), "-o", str(tmp_path / "x.zip")]) == 2
    assert "pass --format" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "absent.npz"), "-o", str(tmp_path / "x.glb")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["export", str(src), "-o", str(tmp_path / "x.glb"), "--targets", "0"]) == 2
