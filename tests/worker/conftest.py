"""A live stack for integration tests: real Redis broker, a real ``python -m worker`` subprocess, and
the API in process (TestClient) on the same settings."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
REDIS_URL = os.environ.get("PSFA_TEST_REDIS_URL", "redis://127.0.0.1:6379/0")


def _redis_ok() -> bool:
    import redis

    try:
        return bool(redis.Redis.from_url(REDIS_URL, socket_connect_timeout=1).ping())
    except Exception:  # noqa: BLE001
        return False


@dataclass
class Stack:
    env: dict
    settings: object
    api: object
    workers: list = field(default_factory=list)
    logs: list = field(default_factory=list)

    def start_worker(self, name: str) -> subprocess.Popen:
        log = open(Path(self.env["PSFA_DATA_DIR"]) / f"worker-{name}.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "worker", "--concurrency", "1", "--name", f"{name}@%h"],
                                cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True)
        self.workers.append(proc)
        self.logs.append(log)
        return proc

    def kill9(self, proc: subprocess.Popen) -> None:
        """SIGKILL the worker and its pool children (a crash: no cleanup at all)."""
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)

    def wait_workers(self, n: int = 1, timeout: float = 60.0) -> None:
        from service.registry.queries import live_workers

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if len(live_workers(self.api.app.state.registry, within_s=3)) >= n:
                return
            time.sleep(0.2)
        raise AssertionError(f"no live worker heartbeat within {timeout} s: {self.worker_log()}")

    def worker_log(self) -> str:
        out = []
        for p in sorted(Path(self.env["PSFA_DATA_DIR"]).glob("worker-*.log")):
            out.append(f"--- {p.name}\n" + p.read_text(errors="replace")[-3000:])
        return "\n".join(out)

    def stop(self) -> None:
        for proc in self.workers:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGTERM)
                try:
                    proc.wait(15)
                except subprocess.TimeoutExpired:
                    os.killpg(proc.pid, signal.SIGKILL)
                    proc.wait()
        for log in self.logs:
            log.close()


@pytest.fixture(scope="module")
def short_clip(shared_data, tmp_path_factory) -> Path:
    """The first 22 s of v_tedlieu_01 (stream copy; tracking wants 20 s): cheaper for the cancel and crash
    tests."""
    import imageio_ffmpeg

    out = tmp_path_factory.mktemp("clips") / "tedlieu_22s.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i",
                    str(shared_data / "videos" / "v_tedlieu_01.mp4"), "-t", "22", "-c", "copy", str(out)], check=True)
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    if not _redis_ok():
        pytest.skip(f"Redis not reachable at {REDIS_URL} (set PSFA_TEST_REDIS_URL)")
    sys.path.insert(0, str(REPO / "tests" / "service"))
    from svc_api import make_api

    data = tmp_path_factory.mktemp("stack")
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_") or k == "PSFA_SHARED_DATA"}
    env.update({"PSFA_DATA_DIR": str(data), "PSFA_BROKER_URL": REDIS_URL,
                "PSFA_BROKER_KEY_PREFIX": f"psfa-test-{uuid.uuid4().hex[:8]}:", "PSFA_JOB_LEASE_S": "6",
                "PSFA_WORKER_HEARTBEAT_S": "1", "PSFA_BOOTSTRAP_DEV_KEYS": "false", "PSFA_LOG_LEVEL": "INFO",
                "PSFA_ENROLL_MIN_SECONDS": "5"})
    overrides = {"broker_url": env["PSFA_BROKER_URL"], "broker_key_prefix": env["PSFA_BROKER_KEY_PREFIX"],
                 "job_lease_s": 6.0, "worker_heartbeat_s": 1.0, "enroll_min_seconds": 5.0}
    api = make_api(data, **overrides)
    s = Stack(env, api.settings, api)
    s.start_worker("w1")
    try:
        s.wait_workers(1)
        yield s
    finally:
        s.stop()
        api.client.close()
        api.app.state.registry.dispose()
