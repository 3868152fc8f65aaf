"""Several API processes (``PSFA_API_WORKERS``): the supervisor's state reaches each of them through its
state file, the access log follows the settings, and ``python -m service`` serves with two processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time

import httpx
import pytest

from psfa.settings import Settings
from service import __main__ as entry
from service.supervisor import SupervisorStateFile, WorkerSupervisor, write_state_file


def test_the_state_file_carries_the_supervisors_state(tmp_path) -> None:
    path = tmp_path / "run" / "embedded-worker.json"
    reader = SupervisorStateFile(path, os.getpid())
    assert reader.status()["state"] == "unknown"  # nothing written yet
    sup = WorkerSupervisor(lambda: subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"]),
                           state_file=path, stop_timeout_s=5)
    sup.start()
    try:
        deadline = time.monotonic() + 20
        while reader.status()["state"] != "running" and time.monotonic() < deadline:
            time.sleep(0.05)
        assert reader.status() == sup.status() and reader.status()["pid"]
    finally:
        sup.stop()
    assert reader.status()["state"] == "stopped"
    assert SupervisorStateFile(path, os.getpid() + 1).status()["state"] == "unknown"  # another parent's file
    write_state_file(path, {"state": "restarting", "restarts": 2})
    assert reader.status() == {"state": "restarting", "restarts": 2}


def test_access_log_only_at_debug_unless_set(tmp_path) -> None:
    s = Settings(data_dir=tmp_path)
    assert entry.access_log(s) is False
    assert entry.access_log(s.model_copy(update={"log_level": "DEBUG"})) is True
    assert entry.access_log(s.model_copy(update={"access_log": True})) is True
    assert entry.access_log(s.model_copy(update={"log_level": "debug", "access_log": False})) is False


def test_api_process_app_reads_the_parents_state(settings_env, monkeypatch) -> None:
    monkeypatch.setenv(entry._SUPERVISED_ENV, str(os.getppid()))
    app = entry.api_process_app()
    assert isinstance(app.state.worker_supervisor, SupervisorStateFile)
    assert app.state.worker_supervisor.owner_pid == os.getppid()
    monkeypatch.delenv(entry._SUPERVISED_ENV)
    assert entry.api_process_app().state.worker_supervisor is None  # a parent that supervises nothing
    app.state.registry.dispose()


def test_the_served_app_warms_its_fast_path_when_it_starts(settings_env) -> None:
    """The serving process's app loads the fast path's models in its lifespan (a startup event handler
    beside a lifespan never runs: the fast path then stayed cold and every short animation queued);
    an app built by ``create_app`` alone (tests) leaves that to its caller."""
    from fastapi.testclient import TestClient

    from service.app import create_app

    settings = Settings()
    plain = create_app(settings)  # also migrates the fresh registry
    with TestClient(plain):
        assert not plain.state.fast_animate.ctx.warm.started
    app = entry.served_app(settings)
    with TestClient(app) as client:
        app.state.fast_animate.ctx.warm.wait(300)
        fast = client.get("/v1/health").json()["fast_path"]
        assert fast["enabled"] and fast["warm"], app.state.fast_animate.ctx.warm.info


@pytest.mark.slow
def test_two_api_processes_serve_with_the_embedded_worker(tmp_path) -> None:
    """``python -m service`` with ``PSFA_API_WORKERS=2``: two serving processes, health shows the
    supervised worker's state (from the parent's state file) and a live worker's warm state."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_")}
    env.update({"PSFA_DATA_DIR": str(tmp_path / "data"), "PSFA_PORT": str(port), "PSFA_API_WORKERS": "2",
                "PSFA_BOOTSTRAP_DEV_KEYS": "false", "PSFA_WORKER_HEARTBEAT_S": "1", "PSFA_FAST_ANIMATE_SLOTS": "0"})
    log = open(tmp_path / "service.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "service"], env=env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        health = None
        while time.monotonic() < deadline:
            try:
                health = httpx.get(f"http://127.0.0.1:{port}/v1/health", timeout=5).json()
                if health["checks"]["workers"]["ok"] and health["embedded_worker"]["state"] == "running":
                    break
            except httpx.HTTPError:
                pass
            time.sleep(0.3)
        assert health and health["embedded_worker"]["state"] == "running", (tmp_path / "service.log").read_text()[-3000:]
        assert health["embedded_worker"]["pid"] and health["fast_path"] is None
        assert set(health["checks"]["workers"]["models"].values()) <= {"warm", "warming", "cold"}
        # the first serving process may answer before the second has started (a busy 2-core box)
        text = (tmp_path / "service.log").read_text()
        while text.count("Started server process") < 2 and time.monotonic() < deadline + 30:
            time.sleep(0.3)
            text = (tmp_path / "service.log").read_text()
        assert text.count("Started server process") == 2, text[-3000:]
    finally:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
        log.close()
