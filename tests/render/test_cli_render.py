"""``psfa render``."""

from __future__ import annotations

from pathlib import Path

import av
import pytest

from psfa.cli import main
from psfa.export.animation import Animation
from psfa.export.wav import write_wav


def test_render_with_separate_audio(jaw_animation: Animation, egl: None, tmp_path: Path) -> None:
    src = jaw_animation.with_audio(None, 16000).save_npz(tmp_path / "in.npz")
    write_wav(tmp_path / "a.wav", jaw_animation.audio, 16000)
    out = tmp_path / "out.mp4"
    assert main(["render", str(src), "--audio", str(tmp_path / "a.wav"), "-o", str(out), "--size", "128",
                 "--mode", "wireframe"]) == 0
    with av.open(str(out)) as c:
        assert c.streams.video[0].frames == jaw_animation.num_frames
        assert c.streams.audio[0].codec_context.name == "aac"


def test_render_errors(jaw_animation: Animation, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    src = jaw_animation.save_npz(tmp_path / "in.npz")
    assert main(["render", str(src), "-o", str(tmp_path / "x.mp4"), "--mode", "side_by_side"]) == 2
    assert "--ground-truth" in capsys.readouterr().err
    assert main(["render", str(src), "-o", str(tmp_path / "x.mp4"), "--size", "255"]) == 2
    assert "even" in capsys.readouterr().err
