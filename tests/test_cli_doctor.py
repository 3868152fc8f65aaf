from __future__ import annotations

import subprocess
import sys

import psfa
from psfa.doctor import run_checks
from psfa.settings import Settings


def test_version() -> None:
    out = subprocess.run([sys.executable, "-m", "psfa.cli", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and psfa.__version__ in out.stdout


def test_doctor_reports_every_check(settings_env) -> None:
    out = subprocess.run([sys.executable, "-m", "psfa.cli", "doctor"], capture_output=True, text=True, timeout=300)
    for name in ("python", "torch", "mediapipe", "speech embedding", "egl render", "ffmpeg", "espeak-ng", "broker",
                 "database"):
        assert name in out.stdout, out.stdout
    assert out.returncode == 0, out.stdout  # this machine has everything installed by `make test`


def test_doctor_fails_on_unreachable_broker(settings_env, monkeypatch) -> None:
    monkeypatch.setenv("PSFA_BROKER_URL", "redis://127.0.0.1:1/0")
    results = {r.name: r for r in run_checks(Settings())}
    assert not results["broker"].ok and "Redis" in results["broker"].fix
