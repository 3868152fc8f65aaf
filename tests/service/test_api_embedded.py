"""``python -m service`` (``make up``): API + one worker on the embedded defaults, keys printed once,
Ctrl-C stops both processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.slow


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(env: dict, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "service", *args], cwd=REPO, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-f", "psfa-embedded@"], capture_output=True, text=True).stdout.split()
    mine = []
    for p in map(int, out):
        try:
            env = Path(f"/proc/{p}/environ").read_bytes()
        except OSError:
            continue
        if f"PSFA_PORT={os.environ.get('_PSFA_TEST_PORT', '')}".encode() in env:
            mine.append(p)
    return mine


def test_make_up_runs_api_and_worker_and_stops_cleanly(tmp_path, monkeypatch) -> None:
    port = _port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_")}
    env.update({"PSFA_DATA_DIR": str(tmp_path), "PSFA_PORT": str(port), "PSFA_LOG_LEVEL": "INFO",
                "PSFA_WORKER_HEARTBEAT_S": "1"})
    monkeypatch.setenv("_PSFA_TEST_PORT", str(port))
    proc = _start(env)
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 90
        health = None
        while time.monotonic() < deadline:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=2).json()
                if health["checks"]["workers"]["ok"]:
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.5)
        assert health and health["status"] == "ok", health
        assert health["checks"]["broker"]["transport"] == "filesystem"
        assert set(health["checks"]["workers"]["queues"]) == {"cpu", "train"}
        assert (tmp_path / "psfa.db").is_file() and (tmp_path / "broker" / "queue").is_dir()
        workers = _children(proc.pid)
        assert workers, "the embedded worker runs"
    finally:
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        out, _ = proc.communicate(timeout=60)
        lines = out.splitlines()
    keys = [ln.split()[1] for ln in lines if ln.strip().startswith(("admin:", "demo:"))]
    assert len(keys) == 2 and all(k.startswith("psfa_") for k in keys), out[-3000:]
    deadline = time.monotonic() + 30
    while _children(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not _children(proc.pid), "the worker stopped with the API"
    # the keys work, and a second start prints none
    proc2 = _start(env, "--no-worker")
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/v1/subjects", timeout=2,
                              headers={"Authorization": f"Bearer {keys[1]}"})
                break
            except httpx.HTTPError:
                time.sleep(0.3)
        assert r.status_code == 200 and r.json()["items"] == []
    finally:
        proc2.send_signal(signal.SIGINT)
        out2, _ = proc2.communicate(timeout=30)
    assert "psfa_" not in out2
