"""``psfa render --mode arkit``: the psfa mesh beside the reference ARKit face driven by solved weights."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest

from psfa.cli import main
from psfa.export.animation import Animation

pytestmark = pytest.mark.shared_data


def test_render_arkit_side_by_side(egl, jaw_animation: Animation, shared_data: Path, tmp_path: Path,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    out = tmp_path / "arkit.mp4"
    assert main(["render", str(src), "-o", str(out), "--mode", "arkit", "--size", "128",
                 "--arkit-face", str(shared_data / "meshes" / "arkit52")]) == 0
    figures = json.loads(out.with_suffix(".arkit.json").read_text())
    assert figures["frames"] == jaw_animation.num_frames
    assert figures["lip_gap_correlation"] > 0.95  # the ARKit face opens and closes with the psfa mesh
    assert 0.5 < figures["lip_gap_gain"] < 2.0
    with av.open(str(out)) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
        assert c.streams.audio
    assert len(frames) == jaw_animation.num_frames and frames[0].shape[1] == 256
    # both halves show a face (not only background)
    half = frames[0].shape[1] // 2
    assert np.ptp(frames[0][:, :half]) > 50 and np.ptp(frames[0][:, half:]) > 50
    assert "lip-gap correlation" in capsys.readouterr().out


def test_render_arkit_needs_a_face(jaw_animation: Animation, tmp_path: Path, monkeypatch,
                                   capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.delenv("PSFA_ARKIT_FACE", raising=False)
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    assert main(["render", str(src), "-o", str(tmp_path / "x.mp4"), "--mode", "arkit"]) == 2
    assert "--arkit-face" in capsys.readouterr().err
    assert main(["render", str(src), "-o", str(tmp_path / "x.mp4"), "--mode", "arkit", "--arkit-face",
                 str(tmp_path / "none")]) == 2
    assert "no such file" in capsys.readouterr().err
