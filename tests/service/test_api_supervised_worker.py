"""The embedded worker of ``python -m service`` is supervised (issue 16, item 4): restarted with a bounded
exponential backoff after it dies, its state shown in ``GET /v1/health`` and on the admin overview, and
the jobs it was running recovered instead of staying ``running``.

The unit tests drive :class:`service.supervisor.WorkerSupervisor` with tiny real subprocesses; the slow
test starts the real service as ``make up`` does and ``kill -9``s its worker.
"""

from __future__ import annotations

import datetime as dt
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from psfa.settings import Settings
from service.registry import jobs as jobstate
from service.registry.db import Registry
from service.registry.models import (
    TERMINAL,
    Job,
    JobLog,
    JobStatus,
    StyleVersion,
    Subject,
    Tenant,
    WorkerHeartbeat,
    utcnow,
)
from service.supervisor import WorkerSupervisor, expire_leases_of, next_backoff

REPO = Path(__file__).resolve().parents[2]
BASE_MODEL = REPO / "psfa" / "assets" / "base"


def _wait_for(predicate, timeout: float, what: str, interval: float = 0.05):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _python(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code], start_new_session=True)


# backoff ---------------------------------------------------------------------------------------------
def test_backoff_doubles_to_the_cap_and_resets_after_a_stable_run() -> None:
    waits, last = [], 0.0
    for _ in range(8):
        last = next_backoff(last, uptime_s=0.5, min_s=1.0, max_s=30.0, stable_after_s=60.0)
        waits.append(last)
    assert waits == [1.0, 2.0, 4.0, 8.0, 16.0, 30.0, 30.0, 30.0]
    assert next_backoff(30.0, uptime_s=61.0, min_s=1.0, max_s=30.0, stable_after_s=60.0) == 1.0


# the supervisor with real subprocesses ---------------------------------------------------------------
def test_a_crashing_worker_is_restarted_and_its_exits_are_recorded() -> None:
    exited: list[int] = []
    sup = WorkerSupervisor(lambda: _python("import sys; sys.exit(3)"), on_exit=exited.append,
                           backoff_min_s=0.05, backoff_max_s=0.2, stable_after_s=60.0, poll_s=0.02)
    sup.start()
    try:
        st = _wait_for(lambda: (s := sup.status())["restarts"] >= 3 and s, 20, "three restarts")
        assert st["last_exit_code"] == 3 and st["last_exit_at"]
        assert len(exited) >= 3 and len(set(exited)) == len(exited)  # a new process each time
        assert 0.05 <= max(sup.status()["backoff_s"], 0.05) <= 0.2
    finally:
        sup.stop()
    assert sup.status()["state"] == "stopped" and sup.status()["pid"] is None


def test_a_killed_worker_comes_back_and_stop_ends_it() -> None:
    sup = WorkerSupervisor(lambda: _python("import time; time.sleep(60)"), backoff_min_s=0.05,
                           backoff_max_s=0.2, poll_s=0.02, stop_timeout_s=5)
    sup.start()
    try:
        first = _wait_for(lambda: sup.status()["pid"], 10, "the first worker")
        os.kill(first, signal.SIGKILL)
        st = _wait_for(lambda: (s := sup.status())["state"] == "running" and s["pid"] not in (None, first) and s,
                       10, "a second worker")
        assert st["restarts"] == 1 and st["last_exit_code"] == -signal.SIGKILL
        second = st["pid"]
    finally:
        sup.stop()
    assert sup.status()["state"] == "stopped"
    with pytest.raises(ProcessLookupError):
        os.kill(second, 0)  # stopped (and reaped) with the supervisor


def test_a_dead_workers_leases_are_expired_so_its_jobs_are_found_lost(tmp_path) -> None:
    reg = Registry(Settings(data_dir=tmp_path).resolved_database_url)
    reg.upgrade()
    future = utcnow() + dt.timedelta(hours=1)
    with reg.session() as s:
        s.add(Tenant(id="t", name="t"))
        s.add(WorkerHeartbeat(hostname="psfa-embedded@h", pid=4242, queues=["cpu"]))
        s.add(WorkerHeartbeat(hostname="other@h", pid=5151, queues=["cpu"]))
        s.flush()
        for job_id, worker in (("job_dead", "psfa-embedded@h:4243"), ("job_alive", "other@h:5152")):
            s.add(Job(id=job_id, tenant_id="t", kind="animate", status=JobStatus.running.value, worker=worker,
                      lease_until=future, attempts=1, input={}))
    assert jobstate.find_lost(reg) == []
    assert expire_leases_of(reg, 4242) == ["job_dead"]
    assert [j.id for j in jobstate.find_lost(reg)] == ["job_dead"]
    with reg.session() as s:
        assert s.get(Job, "job_alive").lease_until is not None
        assert "died" in s.query(JobLog).filter_by(job_id="job_dead").one().message
    assert expire_leases_of(reg, 999) == []  # an unknown pid touches nothing
    reg.dispose()


# health and dashboard ---------------------------------------------------------------------------------
class _FakeSupervisor:
    def status(self) -> dict:
        return {"state": "restarting", "pid": None, "restarts": 2, "last_exit_code": -9,
                "last_exit_at": "2026-01-01T00:00:00+00:00", "backoff_s": 4.0}


def test_health_and_overview_show_the_embedded_worker(api) -> None:
    assert api.client.get("/v1/health").json()["embedded_worker"] is None  # no supervisor in this process
    api.app.state.worker_supervisor = _FakeSupervisor()
    body = api.client.get("/v1/health").json()
    assert body["embedded_worker"]["state"] == "restarting" and body["embedded_worker"]["restarts"] == 2
    assert api.client.post("/v1/session", json={"api_key": api.admin}).status_code == 200
    page = api.client.get("/admin")
    assert page.status_code == 200
    assert 'id="embedded-worker" data-state="restarting"' in page.text
    assert "restarts 2" in page.text and "last exit code -9" in page.text


# the real service -------------------------------------------------------------------------------------
def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _seed(data: Path) -> tuple[Registry, str]:
    """A tenant key and a ready subject whose style version is the shipped base checkpoint (rows and
    files only: no enrollment)."""
    from service.auth import create_key, create_tenant

    reg = Registry(Settings(data_dir=data).resolved_database_url)
    reg.upgrade()
    create_tenant(reg, "Tenant A", "ten_a")
    key, _ = create_key(reg, "ten_a", "a")
    shutil.copytree(BASE_MODEL, data / "artifacts" / "styles" / "base")
    style_dim = 32
    with reg.session() as s:
        s.add(Subject(id="sub_base", tenant_id="ten_a", name="base", status="ready",
                      current_style_version_id="sty_base"))
        s.flush()
        s.add(StyleVersion(id="sty_base", tenant_id="ten_a", subject_id="sub_base", version=1,
                           code=[0.0] * style_dim, checkpoint_key="styles/base"))
    return reg, key


@pytest.mark.slow
def test_kill9_of_the_embedded_worker_is_recovered(tmp_path) -> None:
    """``make up``; kill -9 the worker while it runs a job: the supervisor restarts it, readiness is 200
    again with the new worker's heartbeat, the interrupted job ends ``failed``/``worker-lost`` (its attempt
    cap is 1 here) instead of staying ``running``, and a new job succeeds."""
    data = tmp_path / "data"
    data.mkdir()
    reg, key = _seed(data)
    port = _port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_")}
    env.update({"PSFA_DATA_DIR": str(data), "PSFA_PORT": str(port), "PSFA_BOOTSTRAP_DEV_KEYS": "false",
                "PSFA_WORKER_HEARTBEAT_S": "1", "PSFA_JOB_LEASE_S": "30", "PSFA_JOB_MAX_ATTEMPTS": "1",
                "PSFA_LOG_LEVEL": "INFO"})
    base, headers = f"http://127.0.0.1:{port}", {"Authorization": f"Bearer {key}"}
    log_path = tmp_path / "service.log"
    log = open(log_path, "wb")
    proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=REPO, env=env, stdout=log,
                            stderr=subprocess.STDOUT)

    def health() -> dict | None:
        try:
            return httpx.get(f"{base}/v1/health", timeout=5).json()
        except httpx.HTTPError:
            return None

    def ready_with_worker(pid_not: int | None = None) -> dict | None:
        h = health()
        w = h and h["embedded_worker"]
        if not w or w["state"] != "running" or w["pid"] == pid_not:
            return None
        with reg.session() as s:  # the worker itself (not a stale row) is beating
            if s.query(WorkerHeartbeat).filter_by(pid=w["pid"]).one_or_none() is None:
                return None
        try:
            ready = httpx.get(f"{base}/v1/health/ready", timeout=5).status_code == 200
        except httpx.HTTPError:
            return None
        return w if ready else None

    def job(job_id: str) -> dict:
        return httpx.get(f"{base}/v1/jobs/{job_id}", headers=headers, timeout=5).json()

    def animate(text: str, outputs: list[str]) -> str:
        r = httpx.post(f"{base}/v1/animations", headers=headers, timeout=10,
                       json={"text": text, "subject_id": "sub_base", "outputs": outputs})
        assert r.status_code == 202, r.text
        return r.json()["id"]

    try:
        first = _wait_for(ready_with_worker, 45, "the service and its worker", interval=0.3)
        long_text = "the quick brown fox jumps over the lazy dog " * 6
        victim = animate(long_text, ["npz", "mp4"])
        running = _wait_for(lambda: (j := job(victim))["status"] != "queued" and j, 30, "the job to start",
                            interval=0.1)
        assert running["status"] == "running", running
        os.kill(first["pid"], signal.SIGKILL)
        second = _wait_for(lambda: ready_with_worker(pid_not=first["pid"]), 30, "the restarted worker",
                           interval=0.3)
        assert second["restarts"] == 1 and second["last_exit_code"] == -signal.SIGKILL
        lost = _wait_for(lambda: (j := job(victim))["status"] in TERMINAL and j, 15, "the lost job to end",
                         interval=0.3)
        assert lost["status"] == "failed" and lost["error"]["code"] == "worker-lost", lost
        fresh = animate("hello there", ["npz"])
        done = _wait_for(lambda: (j := job(fresh))["status"] in TERMINAL and j, 30,
                         "the new job", interval=0.3)
        assert done["status"] == "succeeded", done
    except AssertionError as e:
        raise AssertionError(f"{e}\n--- service log\n{log_path.read_text(errors='replace')[-6000:]}") from None
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(40)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()
        reg.dispose()
    text = log_path.read_text(errors="replace")
    assert "exited with code -9" in text and "restart 1 in 1.0 s" in text, text[-4000:]
    _wait_for(lambda: not _alive(second["pid"]), 30, "the restarted worker to stop with the service", 0.3)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
