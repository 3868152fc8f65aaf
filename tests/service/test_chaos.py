"""A bounded chaos suite (issue 16), loopback only, against the real service as ``make up`` runs it
(``python -m service``: uvicorn + the supervised embedded worker) on SQLite, a local artifact store and a
private ``redis-server`` broker (append-only file, as deployed); every animation goes through the
broker and the worker (the API's own fast path for short ones is off). One service serves the whole module;
each test breaks one thing and checks what clients see and what is stored:

- concurrent duplicate POSTs with one Idempotency-Key (JSON and uploads): one job, run once;
- slow-loris bodies (trickled, stalled): 408 within a bounded time, other requests served meanwhile;
- ``kill -9`` of the worker mid-animate and mid-enroll: restarted, the job retried to success;
- a Redis restart: the API keeps answering, the running job goes on, a job posted while it is down
  is published afterwards, both end ``succeeded``, each run once;
- a read-only artifact store (a read-only bind mount, as root): 503 at the API, jobs fail
  ``storage-unavailable``, all back once writable;
- ``kill -9`` of the API mid-upload (body half sent; upload being checked), then a restart: nothing
  half-stored (no rows, no objects, the upload spool emptied).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from sqlalchemy import func, select
from svc_enroll import enroll_until_tracked, job_log_messages
from svc_procs import Proc, RedisServer, base_env, free_port, python, send_slowly, wait_until
from test_api_idempotency_races import N, _fire, _statuses
from test_api_supervised_worker import _seed

from service.registry.models import TERMINAL, Artifact, Job, StyleVersion, Subject

pytestmark = [pytest.mark.integration, pytest.mark.slow]

LONG_TEXT = "the quick brown fox jumps over the lazy dog " * 6
#: body pacing of the service under test: a slow loris is cut after about GRACE + IDLE seconds
IDLE_S, GRACE_S = 2.0, 2.0


class Chaos:
    """The service under test, its broker, and a view of its registry and artifact store."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.data = root / "data"
        self.data.mkdir()
        self.registry, self.key = _seed(self.data)
        self.redis = RedisServer(root / "redis").start()
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = base_env(PSFA_DATA_DIR=str(self.data), PSFA_PORT=str(self.port), PSFA_BROKER_URL=self.redis.url,
                            PSFA_BOOTSTRAP_DEV_KEYS="false", PSFA_LOG_LEVEL="INFO", PSFA_WORKER_HEARTBEAT_S="1",
                            PSFA_JOB_LEASE_S="6", PSFA_ENROLL_MIN_SECONDS="1", PSFA_MAX_UPLOAD_MB="20",
                            PSFA_BODY_IDLE_TIMEOUT_S=str(IDLE_S), PSFA_BODY_RATE_GRACE_S=str(GRACE_S),
                            PSFA_FAST_ANIMATE_MAX_S="0")  # every job through the broker and the worker
        self.service: Proc | None = None
        self.generation = 0

    # processes -----------------------------------------------------------------------------------
    def start(self) -> None:
        self.generation += 1
        self.service = python(f"service-{self.generation}", ["service"], self.env, self.root).start()
        wait_until(self.worker_ready, 90, "the service and its worker", 0.3, self.logs)

    def worker_ready(self) -> dict | None:
        """The embedded worker's state once readiness is 200 with its own heartbeat."""
        try:
            health = httpx.get(self.url + "/v1/health", timeout=5).json()
            ready = httpx.get(self.url + "/v1/health/ready", timeout=5).status_code == 200
        except (httpx.HTTPError, ValueError):
            return None
        w = health.get("embedded_worker")
        return w if ready and w and w["state"] == "running" and self.beating(w["pid"]) else None

    def beating(self, pid: int) -> bool:
        from service.registry.models import WorkerHeartbeat

        with self.registry.session() as s:
            return s.scalar(select(WorkerHeartbeat.hostname).where(WorkerHeartbeat.pid == pid)) is not None

    def logs(self) -> str:
        return self.service.tail(6000) if self.service else ""

    def stop(self) -> None:
        if self.service is not None:
            self.service.stop(signal.SIGINT, timeout=60)
        self.redis.stop()
        self.registry.dispose()

    # API -----------------------------------------------------------------------------------------
    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}

    def job(self, job_id: str) -> dict:
        return httpx.get(f"{self.url}/v1/jobs/{job_id}", headers=self.headers, timeout=10).json()

    def wait_job(self, job_id: str, until=lambda j: j["status"] in TERMINAL, timeout: float = 120) -> dict:
        return wait_until(lambda: (lambda j: j if until(j) else None)(self.job(job_id)), timeout,
                          f"job {job_id}", 0.2, self.logs)

    def animate(self, text: str = "hello there", outputs: tuple[str, ...] = ("npz",), **headers: str) -> httpx.Response:
        return httpx.post(self.url + "/v1/animations", headers={**self.headers, **headers}, timeout=30,
                          json={"text": text, "subject_id": "sub_base", "outputs": list(outputs)})

    def count(self, model, *where) -> int:
        with self.registry.session() as s:
            return s.scalar(select(func.count()).select_from(model).where(*where))

    def artifacts_of(self, job_id: str) -> list[str]:
        with self.registry.session() as s:
            return sorted(s.scalars(select(Artifact.kind).where(Artifact.job_id == job_id)))

    def stored_files(self) -> list[str]:
        root = self.data / "artifacts" / "tenants"
        return sorted(p.relative_to(root).as_posix() for p in root.rglob("*") if p.is_file()) if root.is_dir() else []

    def spool(self) -> list[Path]:
        folder = self.data / "tmp" / "uploads"
        return sorted(folder.iterdir()) if folder.is_dir() else []


@pytest.fixture(scope="module")
def chaos(tmp_path_factory) -> Iterator[Chaos]:
    c = Chaos(tmp_path_factory.mktemp("chaos"))
    try:
        c.start()
        yield c
    finally:
        c.stop()


@pytest.fixture(scope="module")
def observed(artifacts_dir) -> Iterator[dict]:
    """What each test saw (times, statuses), written to test-artifacts/chaos.json for
    docs/benchmarks/reliability.md."""
    import json

    facts: dict = {"loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    yield facts
    facts["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    (artifacts_dir / "chaos.json").write_text(json.dumps(facts, indent=2))


def _nothing_half_stored(c: Chaos) -> None:
    """Every artifact row has its file, and every stored file under tenants/ belongs to something the
    registry knows: an artifact row, a style version's checkpoint folder, or an enroll job's tracking."""
    with c.registry.session() as s:
        keys = set(s.scalars(select(Artifact.storage_key).where(Artifact.storage_key.like("tenants/%"))))
        folders = [k + "/" for k in s.scalars(select(StyleVersion.checkpoint_key))]
        jobs = set(s.scalars(select(Job.id).where(Job.kind == "enroll")))
    files = {f"tenants/{f}" for f in c.stored_files()}
    assert keys <= files, sorted(keys - files)
    orphans = [f for f in files - keys if not any(f.startswith(d) for d in folders)
               and not ("/recordings/" in f and f.split("/recordings/")[1].split("/")[0] in jobs)]
    assert not orphans, orphans


# concurrent duplicate POSTs ----------------------------------------------------------------------------
def test_concurrent_duplicate_posts_make_one_job_run_once(chaos: Chaos, media: dict[str, Path],
                                                          observed: dict) -> None:
    """The idempotency race test's barrier-released clients, against the real service: six JSON POSTs
    and six uploads, one key each: every answer is 202 with one job id, each job runs exactly once."""
    before = chaos.count(Job)
    key = f"chaos-{uuid.uuid4().hex[:8]}"
    rs = _fire(N, lambda c, i: c.post(f"{chaos.url}/v1/animations", json={"text": "one job only",
                                                                           "subject_id": "sub_base"},
                                      headers={**chaos.headers, "Idempotency-Key": key}))
    assert _statuses(rs) == {202: N}, [(r.status_code, r.text) for r in rs]
    wav = media["wav"].read_bytes()
    key2 = key + "-upload"
    ups = _fire(N, lambda c, i: c.post(f"{chaos.url}/v1/animations", data={"subject_id": "sub_base"},
                                       files={"audio": ("a.wav", wav, "audio/wav")},
                                       headers={**chaos.headers, "Idempotency-Key": key2}))
    assert _statuses(ups) == {202: N}, [(r.status_code, r.text) for r in ups]
    ids = {r.json()["id"] for r in rs} | {r.json()["id"] for r in ups}
    assert len(ids) == 2 and chaos.count(Job) == before + 2
    for job_id in ids:
        job = chaos.wait_job(job_id, timeout=90)
        assert job["status"] == "succeeded" and job["attempts"] == 1, job
        assert chaos.artifacts_of(job_id).count("npz") == 1
    assert chaos.count(Artifact, Artifact.kind == "upload-audio") == 1
    observed["duplicates"] = {"json": dict(_statuses(rs)), "upload": dict(_statuses(ups)), "jobs": len(ids)}
    _nothing_half_stored(chaos)


# slow-loris bodies --------------------------------------------------------------------------------------
def _slow_client(port: int, head: bytes, every_s: float | None, out: list, i: int) -> None:
    """One slow-loris client: ``out[i]`` = (seconds until the server closed, what it answered)."""
    out[i] = send_slowly(port, head, every_s, filler=b"a", limit_s=30.0, idle_s=1.0)


def test_slow_loris_bodies_get_408_without_blocking_others(chaos: Chaos, observed: dict) -> None:
    auth = f"Authorization: Bearer {chaos.key}\r\n".encode()
    json_head = (b"POST /v1/animations HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n" + auth +
                 b"Content-Length: 5000\r\n\r\n{")
    part = b"--b\r\nContent-Disposition: form-data; name=\"video\"; filename=\"v.mp4\"\r\n\r\n\x00\x00"
    multipart_head = (b"POST /v1/subjects HTTP/1.1\r\nHost: x\r\n" + auth +
                      b"Content-Type: multipart/form-data; boundary=b\r\nTransfer-Encoding: chunked\r\n\r\n" +
                      f"{len(part):x}\r\n".encode() + part + b"\r\n")
    clients = [(json_head, 0.3)] * 6 + [(multipart_head, None), (json_head, None)]  # trickling, then stalled
    jobs_before, subjects_before = chaos.count(Job), chaos.count(Subject)
    out: list = [None] * len(clients)
    threads = [threading.Thread(target=_slow_client, args=(chaos.port, head, every, out, i))
               for i, (head, every) in enumerate(clients)]
    latencies: list[float] = []
    for t in threads:
        t.start()
    t_end = time.monotonic() + GRACE_S + IDLE_S + 1
    with httpx.Client(timeout=10) as client:
        while time.monotonic() < t_end:  # other requests while the slow ones hold their connections
            t0 = time.perf_counter()
            r = client.get(f"{chaos.url}/v1/jobs", headers=chaos.headers)
            latencies.append(time.perf_counter() - t0)
            assert r.status_code == 200, r.text
            time.sleep(0.05)
    for t in threads:
        t.join(40)
    for seconds, answer in out:
        assert answer.startswith(b"HTTP/1.1 408"), answer[:300]
        assert b"request-timeout" in answer and b"connection: close" in answer.lower()
        assert seconds < GRACE_S + IDLE_S + 4, seconds  # cut in bounded time, not held open
    assert len(latencies) >= 10 and max(latencies) < 3.0, latencies
    observed["slow_loris"] = {"clients": len(clients), "seconds_to_408": sorted(round(s, 2) for s, _ in out),
                              "other_requests": len(latencies),
                              "other_p50_ms": round(1e3 * sorted(latencies)[len(latencies) // 2], 1),
                              "other_max_ms": round(1e3 * max(latencies), 1)}
    assert chaos.count(Job) == jobs_before and chaos.count(Subject) == subjects_before
    assert not chaos.spool()


# kill -9 of the worker -----------------------------------------------------------------------------------
def test_kill9_worker_mid_animate_is_retried_to_success(chaos: Chaos, observed: dict) -> None:
    first = chaos.worker_ready()
    assert first, chaos.logs()
    r = chaos.animate(LONG_TEXT, ("npz", "mp4"))
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    chaos.wait_job(job_id, until=lambda j: j["status"] in TERMINAL or (
        j["status"] == "running" and j["progress"]["stage"] not in ("queued", "starting")), timeout=60)
    os.kill(first["pid"], signal.SIGKILL)
    killed = time.monotonic()
    second = wait_until(lambda: (w := chaos.worker_ready()) and w["pid"] != first["pid"] and w, 60,
                        "the restarted worker", 0.3, chaos.logs)
    assert second["restarts"] == first["restarts"] + 1 and second["last_exit_code"] == -signal.SIGKILL
    ready_after = time.monotonic() - killed
    job = chaos.wait_job(job_id, timeout=120)
    assert job["status"] == "succeeded" and job["attempts"] == 2, (job, chaos.logs())
    assert chaos.artifacts_of(job_id) == ["mp4", "npz", "speech"]  # the dead attempt registered nothing
    observed["kill9_mid_animate"] = {"ready_again_s": round(ready_after, 1),
                                     "done_after_kill_s": round(time.monotonic() - killed, 1),
                                     "status": job["status"], "attempts": job["attempts"],
                                     "artifacts": chaos.artifacts_of(job_id)}
    _nothing_half_stored(chaos)


def test_kill9_worker_mid_enroll_is_retried_to_success(chaos: Chaos, short_clip: Path, observed: dict) -> None:
    first = chaos.worker_ready()
    assert first, chaos.logs()
    subject_id, job_id, at_kill = enroll_until_tracked(chaos, short_clip)
    os.kill(first["pid"], signal.SIGKILL)
    killed = time.monotonic()
    job = chaos.wait_job(job_id, timeout=240)
    assert job["status"] == "succeeded" and job["attempts"] == 2, (job, chaos.logs())
    logs = job_log_messages(chaos, job_id)
    assert any("died; its lease was expired" in m for m in logs), "\n".join(logs)
    assert any("reusing the tracking" in m for m in logs), "\n".join(logs)
    assert chaos.count(StyleVersion, StyleVersion.subject_id == subject_id) == 1
    subject = httpx.get(f"{chaos.url}/v1/subjects/{subject_id}", headers=chaos.headers, timeout=10).json()
    assert subject["status"] == "ready", subject
    observed["kill9_mid_enroll"] = {"killed_at_stage": at_kill["progress"]["stage"],
                                    "done_after_kill_s": round(time.monotonic() - killed, 1),
                                    "status": job["status"], "attempts": job["attempts"],
                                    "style_versions": len(subject["style_versions"])}
    _nothing_half_stored(chaos)


# Redis restart -------------------------------------------------------------------------------------------
def test_redis_restart_keeps_the_api_answering_and_jobs_finish(chaos: Chaos, observed: dict) -> None:
    assert chaos.worker_ready(), chaos.logs()
    r = chaos.animate(LONG_TEXT, ("npz", "mp4"))
    running = r.json()["id"]
    chaos.wait_job(running, until=lambda j: j["status"] != "queued", timeout=60)
    chaos.redis.stop(signal.SIGTERM)
    try:
        t0 = time.perf_counter()
        assert httpx.get(f"{chaos.url}/v1/jobs/{running}", headers=chaos.headers, timeout=10).status_code == 200
        health = httpx.get(chaos.url + "/v1/health", timeout=10)
        assert health.status_code == 200 and health.json()["checks"]["broker"]["ok"] is False, health.text
        ready = httpx.get(chaos.url + "/v1/health/ready", timeout=10)
        assert ready.status_code == 503 and "broker" in ready.json()["failed"], ready.text
        posted = chaos.animate("posted while the broker is down")
        assert posted.status_code == 202, posted.text  # accepted: the job is in the registry
        assert posted.json()["status"] == "queued" and posted.json()["progress"]["stage"] == "unpublished"
        down_s = time.perf_counter() - t0
        assert down_s < 15
    finally:
        chaos.redis.start()
    back = time.monotonic()
    outcome = {}
    for job_id in (running, posted.json()["id"]):
        job = chaos.wait_job(job_id, timeout=150)
        assert job["status"] == "succeeded" or (job["status"] == "failed" and job["error"]["code"] not in
                                                 ("internal-error",)), (job, chaos.logs())
        outcome[job_id] = {"status": job["status"], "attempts": job["attempts"],
                           "done_after_restart_s": round(time.monotonic() - back, 1)}
    assert chaos.wait_job(posted.json()["id"])["status"] == "succeeded"
    # the job running through the outage went on (before: Celery SIGTERMed it on the lost connection, and
    # a pool process that swallowed the SystemExit hung with its lease renewed: both jobs stuck)
    assert outcome[running] == {**outcome[running], "status": "succeeded", "attempts": 1}
    assert chaos.artifacts_of(running) == ["mp4", "npz", "speech"]  # a text job keeps its speech too
    observed["redis_restart"] = {"requests_while_down_s": round(down_s, 2), "post_while_down": posted.status_code,
                                 "post_stage": posted.json()["progress"]["stage"],
                                 "running_job": outcome[running], "posted_job": outcome[posted.json()["id"]]}
    wait_until(chaos.worker_ready, 60, "readiness after the restart", 0.3, chaos.logs)
    _nothing_half_stored(chaos)


# read-only artifact store ----------------------------------------------------------------------------------
def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def test_read_only_artifact_store(chaos: Chaos, media: dict[str, Path], observed: dict) -> None:
    """The artifact folder remounted read-only (a bind mount: needs root): writes fail with EROFS."""
    root = str(chaos.data / "artifacts")
    if os.geteuid() != 0 or not _mount("--bind", root, root):
        pytest.skip("a read-only bind mount needs root (and mount privileges)")
    try:
        assert _mount("-o", "remount,bind,ro", root), "remount read-only"
        ready = httpx.get(chaos.url + "/v1/health/ready", timeout=10)
        assert ready.status_code == 503 and ready.json()["failed"] == ["storage"], ready.text
        jobs_before = chaos.count(Job)
        with open(media["wav"], "rb") as f:
            up = httpx.post(chaos.url + "/v1/animations", headers=chaos.headers, timeout=30,
                            data={"subject_id": "sub_base"}, files={"audio": ("a.wav", f, "audio/wav")})
        assert up.status_code == 503 and up.json()["code"] == "storage-unavailable", up.text
        assert int(up.headers["retry-after"]) > 0 and chaos.count(Job) == jobs_before and not chaos.spool()
        r = chaos.animate("the outputs cannot be written")
        assert r.status_code == 202, r.text
        job = chaos.wait_job(r.json()["id"], timeout=90)
        assert job["status"] == "failed" and job["error"]["code"] == "storage-unavailable", job
        assert chaos.artifacts_of(job["id"]) == []
        observed["read_only_store"] = {"ready": ready.status_code, "upload": [up.status_code, up.json()["code"]],
                                       "text_job": [job["status"], job["error"]["code"]]}
    finally:
        subprocess.run(["umount", root], check=False)
    wait_until(chaos.worker_ready, 30, "readiness once writable", 0.3, chaos.logs)
    r = chaos.animate("writable again")
    assert chaos.wait_job(r.json()["id"], timeout=90)["status"] == "succeeded"
    _nothing_half_stored(chaos)


# API restart mid-upload ------------------------------------------------------------------------------------
def _start_upload(port: int, key: str, video: bytes, fraction: float) -> socket.socket:
    """A raw multipart upload of ``video`` to POST /v1/subjects, of which ``fraction`` is sent."""
    boundary = "chaosboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\ncut\r\n--{boundary}\r\n"
            "Content-Disposition: form-data; name=\"video\"; filename=\"v.mp4\"\r\nContent-Type: video/mp4\r\n\r\n"
            ).encode()
    body = head + video + f"\r\n--{boundary}--\r\n".encode()
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    s.sendall((f"POST /v1/subjects HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {key}\r\n"
               f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {len(body)}\r\n\r\n"
               ).encode() + body[: int(len(body) * fraction)])
    return s


def test_api_kill9_mid_upload_then_restart_stores_nothing(chaos: Chaos, tmp_path: Path, observed: dict) -> None:
    from svc_media import make_video

    video = make_video(tmp_path / "long.mp4", 20.0, size=96).read_bytes()
    subjects, artifacts, files = chaos.count(Subject), chaos.count(Artifact), chaos.stored_files()
    # 1. the body half sent
    sock = _start_upload(chaos.port, chaos.key, video, 0.5)
    time.sleep(0.3)
    chaos.service.kill9()
    sock.close()
    # 2. the whole body sent, killed while the upload is checked (its spool file exists)
    chaos.start()
    sock = _start_upload(chaos.port, chaos.key, video, 1.0)
    wait_until(chaos.spool, 20, "the upload's spool file", 0.005, chaos.logs)
    chaos.service.kill9()
    sock.close()
    left = len(chaos.spool())
    assert left, "the killed process left its spool file"
    chaos.start()  # a restart sweeps it: its lock died with the process
    assert not chaos.spool()
    assert chaos.count(Subject) == subjects and chaos.count(Artifact) == artifacts
    assert chaos.stored_files() == files
    observed["api_kill9_mid_upload"] = {"upload_bytes": len(video), "spool_files_left_by_kill": left,
                                        "spool_after_restart": 0, "new_subjects": 0, "new_artifacts": 0}
    _nothing_half_stored(chaos)
