"""Shared fixtures. Test data from ``../shared/data`` is used in place and never copied into the repo."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("PSFA_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The folder of real test clips; skips the test with a reason when it is absent."""
    if not (SHARED_DATA / "MANIFEST.tsv").is_file():
        pytest.skip(f"real test clips not found at {SHARED_DATA} (set PSFA_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture()
def settings_env(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Point every PSFA_* location at a fresh temporary data directory."""
    for key in list(os.environ):
        if key.startswith("PSFA_") and key != "PSFA_SHARED_DATA":
            monkeypatch.delenv(key)
    monkeypatch.setenv("PSFA_DATA_DIR", str(tmp_path / "data"))
    return tmp_path / "data"


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    """Where tests keep files a person may want to look at (screenshots, videos); not committed."""
    path = REPO / "test-artifacts"
    path.mkdir(exist_ok=True)
    return path


def _tone_burst(onset: float, length: float = 0.1, total: float = 2.0, freq: float = 1000.0) -> np.ndarray:
    """``(total * 16000,)`` float32 audio: silence with a 0.3-amplitude sine of ``freq`` Hz from ``onset`` s."""
    t = np.arange(int(total * 16000)) / 16000
    audio = np.zeros_like(t)
    on = (t >= onset) & (t < onset + length)
    audio[on] = 0.3 * np.sin(2 * np.pi * freq * t[on])
    return audio.astype(np.float32)


@pytest.fixture(scope="session")
def tone_burst():
    """The tone-burst maker (:func:`_tone_burst`) for feature tests."""
    return _tone_burst
