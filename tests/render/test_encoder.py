"""The MP4 writer's audio fitting and input checks (no OpenGL needed)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from psfa.render.encoder import EncodeError, Mp4Writer, fit_audio


def test_fit_audio_pads_and_cuts(caplog: pytest.LogCaptureFixture) -> None:
    a = np.ones(16000, np.float32)
    padded = fit_audio(a, 16000, 1.5)
    assert len(padded) == 24000 and padded[16000:].max() == 0 and padded[:16000].min() == 1
    with caplog.at_level(logging.WARNING):
        cut = fit_audio(a, 16000, 0.5)
    assert len(cut) == 8000 and "cutting" in caplog.text
    assert len(fit_audio(a, 16000, 1.01)) == 16160  # within 40 ms: no warning needed


def test_writer_rejects_bad_frames(tmp_path: Path) -> None:
    with pytest.raises(EncodeError, match="even"):
        Mp4Writer(tmp_path / "x.mp4", 101, 100, 25.0)
    with pytest.raises(EncodeError, match=r"\(64, 64, 3\) uint8"):
        with Mp4Writer(tmp_path / "x.mp4", 64, 64, 25.0) as w:
            w.write(np.zeros((64, 64, 4), np.uint8))
    assert not (tmp_path / "x.mp4").exists()
    with pytest.raises(EncodeError, match="no frames"):
        with Mp4Writer(tmp_path / "y.mp4", 64, 64, 25.0):
            pass
