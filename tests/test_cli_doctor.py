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


def test_a_named_command_builds_only_its_own_parser(capsys) -> None:
    """``psfa track ...`` registers the track command alone (no torch import for tracking), while help
    and unknown commands still list every command."""
    import subprocess
    import sys

    from psfa.cli import build_parser, command_names

    only = build_parser(["-v", "track", "x.mp4", "-o", "out"])
    choices = only._subparsers._group_actions[0].choices
    assert list(choices) == ["track"]
    full = build_parser([])._subparsers._group_actions[0].choices
    assert set(full) == set(command_names()) >= {"track", "train", "animate", "bench"}
    code = "import sys; from psfa.cli import build_parser; build_parser(['track', '--help']) ; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.strip() == "False", out.stderr[-2000:]
