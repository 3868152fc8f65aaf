"""Scale-out, proven: the API and two Celery workers as separate processes, each with its own local
folder (``PSFA_DATA_DIR``), sharing only Redis (the broker), PostgreSQL (the registry) and an S3-protocol
server (moto, over HTTP, through the real boto3 client of service/storage/s3.py). A real enrollment
(``tiny`` preset, 22 s clip) is ``kill -9``ed on its worker after tracking; the other worker finishes it,
reusing the tracking the dead one left in S3; then animations run on a restarted worker whose folder
is empty, and the API serves outputs it never had on disk.
"""

from __future__ import annotations

import io
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from sqlalchemy import select
from svc_enroll import enroll_until_tracked, job_log_messages
from svc_procs import MotoS3, Proc, RedisServer, base_env, postgres_schema, python, wait_until

from service.registry.db import Registry
from service.registry.models import TERMINAL, Artifact, Job

pytestmark = [pytest.mark.integration, pytest.mark.slow]


class Cluster:
    """The processes of one deployment and what they share."""

    def __init__(self, root: Path, db_url: str, redis: RedisServer, s3: MotoS3, bucket: str, port: int) -> None:
        self.root, self.db_url, self.redis, self.s3, self.bucket = root, db_url, redis, s3, bucket
        self.url = f"http://127.0.0.1:{port}"
        self.shared = {"PSFA_DATABASE_URL": db_url, "PSFA_BROKER_URL": redis.url,
                       "PSFA_STORAGE_URL": f"s3://{bucket}/scaleout", **s3.env(),
                       "PSFA_BOOTSTRAP_DEV_KEYS": "false", "PSFA_LOG_LEVEL": "INFO", "PSFA_PORT": str(port),
                       "PSFA_JOB_LEASE_S": "6", "PSFA_WORKER_HEARTBEAT_S": "1", "PSFA_ENROLL_MIN_SECONDS": "5",
                       "PSFA_FAST_ANIMATE_MAX_S": "0"}  # every job on a worker (not the API's fast path)
        self.procs: list[Proc] = []
        self.key = ""
        self.registry = Registry(db_url)

    def env(self, name: str) -> dict[str, str]:
        folder = self.root / name
        folder.mkdir(parents=True, exist_ok=True)
        return base_env(**self.shared, PSFA_DATA_DIR=str(folder))

    def start_api(self) -> Proc:
        import subprocess
        import sys

        env = self.env("api")
        self.key = subprocess.run([sys.executable, "-m", "service", "create-key", "--tenant", "ten_a"], env=env,
                                  capture_output=True, text=True, check=True, timeout=120).stdout.strip()
        return self._start(python("api", ["service", "--no-worker"], env, self.root))

    def start_worker(self, name: str) -> Proc:
        args = ["worker", "--queues", "cpu,train", "--concurrency", "1", "--name", f"{name}@%h"]
        return self._start(python(name, args, self.env(name), self.root))

    def _start(self, proc: Proc) -> Proc:
        self.procs.append(proc.start())
        return proc

    def logs(self) -> str:
        return "\n".join(p.tail(3000) for p in self.procs)

    @property
    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.key}"}

    def get(self, path: str, **kw) -> httpx.Response:
        return httpx.get(self.url + path, headers=self.headers, timeout=30, **kw)

    def job(self, job_id: str) -> dict:
        return self.get(f"/v1/jobs/{job_id}").json()

    def wait_job(self, job_id: str, until=lambda j: j["status"] in TERMINAL, timeout: float = 240) -> dict:
        return wait_until(lambda: (lambda j: j if until(j) else None)(self.job(job_id)), timeout,
                          f"job {job_id}", 0.25, self.logs)

    def live_workers(self) -> int:
        try:
            r = httpx.get(self.url + "/v1/health/ready", timeout=10)
        except httpx.HTTPError:
            return 0
        return r.json()["checks"]["workers"].get("live", 0) if r.status_code == 200 else 0

    def beating(self, name: str) -> bool:
        """Whether worker ``name`` wrote its heartbeat row (a fresh one: rows of dead workers stay)."""
        from service.registry.models import WorkerHeartbeat

        with self.registry.session() as s:
            return s.scalar(select(WorkerHeartbeat.hostname).where(WorkerHeartbeat.hostname.like(f"{name}@%"))) \
                is not None

    def worker_of(self, job_id: str) -> str:
        with self.registry.session() as s:
            return s.scalar(select(Job.worker).where(Job.id == job_id)) or ""

    def stop(self) -> None:
        for p in reversed(self.procs):
            p.stop()
        self.registry.dispose()


@pytest.fixture()
def cluster(tmp_path, s3_server):
    from svc_procs import free_port

    redis = RedisServer(tmp_path / "redis").start()
    with postgres_schema("psfa_scaleout") as db_url:
        c = Cluster(tmp_path, db_url, redis, s3_server, s3_server.new_bucket(), free_port())
        try:
            yield c
        finally:
            c.stop()
            redis.stop()


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_api_and_two_workers_share_only_redis_postgres_and_s3(cluster: Cluster, short_clip: Path,
                                                              tmp_path: Path, artifacts_dir: Path) -> None:
    import json
    import os

    t0 = time.monotonic()
    seen: dict = {"loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    cluster.start_api()
    workers = {"w1": cluster.start_worker("w1"), "w2": cluster.start_worker("w2")}
    wait_until(lambda: cluster.live_workers() >= 2, 90, "the API ready with two live workers", 0.3, cluster.logs)

    # enroll; kill -9 the worker that runs it once its tracking is stored (in S3, not on its disk)
    subject_id, job_id, at_kill = enroll_until_tracked(cluster, short_clip)
    first = cluster.worker_of(job_id)
    victim = first.split("@", 1)[0]
    assert victim in workers, first
    workers[victim].kill9()
    killed = time.monotonic()
    survivor = "w2" if victim == "w1" else "w1"

    job = cluster.wait_job(job_id, timeout=180)
    assert job["status"] == "succeeded", (job["error"], cluster.logs())
    assert job["attempts"] == 2 and cluster.worker_of(job_id).startswith(f"{survivor}@"), cluster.worker_of(job_id)
    logs = job_log_messages(cluster, job_id)
    assert any("was lost" in m for m in logs), "\n".join(logs)
    # the dead worker's tracking, from S3
    assert any("reusing the tracking" in m for m in logs), (at_kill["progress"], "\n".join(logs))
    subject = cluster.get(f"/v1/subjects/{subject_id}").json()
    assert subject["status"] == "ready" and len(subject["style_versions"]) == 1, subject
    seen["enroll"] = {"killed": victim, "at_stage": at_kill["progress"]["stage"], "finished_on": survivor,
                      "attempts": job["attempts"], "done_after_kill_s": round(time.monotonic() - killed, 1)}

    # a replacement worker with an empty folder, then animations: text (npz) and an uploaded audio (npz)
    workers["w3"] = cluster.start_worker("w3")
    wait_until(lambda: cluster.beating("w3"), 60, "the replacement worker's heartbeat", 0.3, cluster.logs)
    from svc_media import make_wav

    wav = make_wav(tmp_path / "speech.wav", 2.0)
    ids = []
    for i in range(2):
        r = httpx.post(cluster.url + "/v1/animations", headers=cluster.headers, timeout=30,
                       json={"text": f"hello number {i}", "subject_id": subject_id, "outputs": ["npz"]})
        assert r.status_code == 202, r.text
        ids.append(r.json()["id"])
    with open(wav, "rb") as f:
        r = httpx.post(cluster.url + "/v1/animations", headers=cluster.headers, timeout=30,
                       data={"subject_id": subject_id, "outputs": "npz"}, files={"audio": ("s.wav", f)})
    assert r.status_code == 202, r.text
    ids.append(r.json()["id"])
    ran_on = set()
    for job_id in ids:
        job = cluster.wait_job(job_id, timeout=120)
        assert job["status"] == "succeeded", (job["error"], cluster.logs())
        ran_on.add(cluster.worker_of(job_id).split("@", 1)[0])
        npz = cluster.get(job["urls"]["artifacts"]["npz"])
        assert npz.status_code == 200
        with np.load(io.BytesIO(npz.content), allow_pickle=False) as d:
            assert d["displacements"].shape[0] == job["output"]["frames"]
    assert ran_on <= {survivor, "w3"}, ran_on

    # no shared folder: every artifact is in S3; the API's folder holds none; no process read another's
    keys = cluster.s3.keys(cluster.bucket, "scaleout/")
    with cluster.registry.session() as s:
        stored = set(s.scalars(select(Artifact.storage_key)))
    assert stored and {f"scaleout/{k}" for k in stored} <= set(keys), (stored, keys)
    assert any("/recordings/" in k for k in keys) and any("/checkpoint/" in k for k in keys), keys
    api_files = _files(tmp_path / "api")
    assert not [f for f in api_files if not f.startswith("tmp/")], api_files  # no artifacts on the API's disk
    assert not _files(tmp_path / "api" / "tmp"), "upload spool left behind"
    assert _files(tmp_path / "w3" / "cache"), "w3 fetched the checkpoint from S3 into its own cache"
    seen.update({"animations": len(ids), "ran_on": sorted(ran_on), "s3_objects": len(keys),
                 "api_folder_files": len(api_files), "seconds": round(time.monotonic() - t0, 1),
                 "loadavg_end": [round(x, 2) for x in os.getloadavg()]})
    (artifacts_dir / "scaleout.json").write_text(json.dumps(seen, indent=2))
    assert time.monotonic() - t0 < 240
