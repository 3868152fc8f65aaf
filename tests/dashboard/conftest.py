"""A live stack for the browser tests: the real app under uvicorn (subprocess, free localhost port), a
real ``python -m worker`` subprocess on Redis (a dedicated db and key prefix; the embedded filesystem
broker when Redis is absent), and Debian chromium driven by Playwright (never a browser download)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
import uuid
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
REDIS_URL = os.environ.get("PSFA_TEST_DASHBOARD_REDIS_URL", "redis://127.0.0.1:6379/11")
CHROMIUM = os.environ.get("PSFA_TEST_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _redis_ok() -> bool:
    try:
        import redis

        return bool(redis.Redis.from_url(REDIS_URL, socket_connect_timeout=1).ping())
    except Exception:  # noqa: BLE001 - any failure: fall back to the filesystem broker
        return False


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Live:
    url: str
    data_dir: Path
    env: dict
    registry: object
    keys: dict[str, str]
    procs: list = field(default_factory=list)
    logs: list = field(default_factory=list)

    def log_tail(self, n: int = 4000) -> str:
        out = []
        for p in sorted(self.data_dir.glob("*.log")):
            out.append(f"--- {p.name}\n" + p.read_text(errors="replace")[-n:])
        return "\n".join(out)

    def api(self, method: str, path: str, key: str, body: bytes | None = None, ctype: str | None = None) -> dict:
        import json

        req = urllib.request.Request(self.url + path, data=body, method=method,
                                     headers={"Authorization": f"Bearer {self.keys[key]}",
                                              **({"Content-Type": ctype} if ctype else {})})
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.loads(r.read() or b"null")

    def enroll(self, key: str, video: Path, name: str, preset: str = "tiny") -> dict:
        """Create a subject through the API (multipart by hand, standard library only)."""
        boundary = uuid.uuid4().hex
        parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="name"\r\n\r\n{name}\r\n'.encode(),
                 f'--{boundary}\r\nContent-Disposition: form-data; name="preset"\r\n\r\n{preset}\r\n'.encode(),
                 f'--{boundary}\r\nContent-Disposition: form-data; name="video"; filename="{video.name}"\r\n'
                 f"Content-Type: video/mp4\r\n\r\n".encode() + video.read_bytes() + b"\r\n",
                 f"--{boundary}--\r\n".encode()]
        return self.api("POST", "/v1/subjects", key, b"".join(parts), f"multipart/form-data; boundary={boundary}")

    def job(self, job_id: str) -> dict:
        return self.api("GET", f"/v1/jobs/{job_id}", "admin")

    def wait_job(self, job_id: str, until, timeout: float) -> dict:
        deadline = time.monotonic() + timeout
        while True:
            job = self.job(job_id)
            if until(job):
                return job
            if time.monotonic() > deadline:
                raise AssertionError(f"job {job_id} stuck at {job['status']} {job['progress']}\n{self.log_tail()}")
            time.sleep(0.3)

    def stop(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
        for f in self.logs:
            f.close()


def _start(live: Live, name: str, args: list[str]) -> subprocess.Popen:
    log = open(live.data_dir / f"{name}.log", "wb")
    proc = subprocess.Popen([sys.executable, *args], cwd=REPO, env=live.env, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    live.procs.append(proc)
    live.logs.append(log)
    return proc


@pytest.fixture(scope="module")
def live(tmp_path_factory) -> Live:
    from psfa.settings import Settings
    from service.auth import create_key, create_tenant
    from service.registry.db import Registry
    from service.registry.queries import live_workers

    data = tmp_path_factory.mktemp("dashboard")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_") or k == "PSFA_SHARED_DATA"}
    port = _free_port()
    env.update({"PSFA_DATA_DIR": str(data), "PSFA_BOOTSTRAP_DEV_KEYS": "false", "PSFA_WORKER_HEARTBEAT_S": "1",
                "PSFA_JOB_LEASE_S": "15", "PSFA_LOG_LEVEL": "INFO", "PSFA_PORT": str(port),
                "PSFA_WORKER_CONCURRENCY": "2"})
    if _redis_ok():
        env.update({"PSFA_BROKER_URL": REDIS_URL, "PSFA_BROKER_KEY_PREFIX": f"psfa-dash-{uuid.uuid4().hex[:8]}:"})
    settings = Settings(data_dir=data)  # the database lives in the data dir, as for the subprocesses
    registry = Registry(settings.resolved_database_url)
    registry.upgrade()
    create_tenant(registry, "Tenant A", "ten_a")
    create_tenant(registry, "Tenant B", "ten_b")
    create_tenant(registry, "Administrators", "admin")
    keys = {"a": create_key(registry, "ten_a", "a")[0], "b": create_key(registry, "ten_b", "b")[0],
            "admin": create_key(registry, "admin", "root", is_admin=True)[0]}
    lv = Live(f"http://127.0.0.1:{port}", data, env, registry, keys)
    _start(lv, "api", ["-m", "uvicorn", "--factory", "service.app:create_app", "--host", "127.0.0.1",
                       "--port", str(port), "--log-level", "warning"])
    _start(lv, "worker", ["-m", "worker", "--concurrency", "2", "--name", f"dash-{port}@%h"])
    try:
        deadline = time.monotonic() + 90
        up = False
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(lv.url + "/v1/health", timeout=2):
                    up = True
            except OSError:
                up = False
            if up and live_workers(registry, within_s=3):
                break
            if any(p.poll() is not None for p in lv.procs):
                raise AssertionError(f"a process of the stack exited\n{lv.log_tail()}")
            time.sleep(0.3)
        else:
            raise AssertionError(f"the stack did not come up in 90 s\n{lv.log_tail()}")
        yield lv
    finally:
        lv.stop()
        registry.dispose()


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no chromium at {CHROMIUM} (set PSFA_TEST_CHROMIUM)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="session")
def faceless_video(tmp_path_factory) -> Path:
    """21 s of a grey picture with noise-burst 'speech': passes the upload checks, fails tracking (no face)."""
    import av

    path = tmp_path_factory.mktemp("media") / "no_face.mp4"
    fps, seconds, sr = 25, 21.0, 16000
    rng = np.random.default_rng(0)
    n = int(seconds * sr)
    t = np.arange(n) / sr
    audio = (0.2 * (np.sin(2 * np.pi * 4 * t) > 0.2) * rng.standard_normal(n)).astype(np.float32)
    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=Fraction(fps))
        vs.width, vs.height, vs.pix_fmt = 64, 64, "yuv420p"
        as_ = out.add_stream("aac", rate=sr)
        as_.layout = "mono"
        frame = np.full((64, 64, 3), 128, np.uint8)
        for _ in range(int(seconds * fps)):
            for pkt in vs.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                out.mux(pkt)
        for pkt in vs.encode(None):
            out.mux(pkt)
        pcm = (audio * 32767).astype(np.int16)
        for k in range(0, n, 1024):
            fr = av.AudioFrame.from_ndarray(pcm[None, k:k + 1024], format="s16", layout="mono")
            fr.sample_rate, fr.pts = sr, k
            for pkt in as_.encode(fr):
                out.mux(pkt)
        for pkt in as_.encode(None):
            out.mux(pkt)
    return path
