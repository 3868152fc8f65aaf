"""Real processes for the multi-process tests (scale-out, chaos): a private ``redis-server`` on a free
loopback port, moto's S3 server (HTTP, spoken to by the real boto3 client), a fresh schema on the local
PostgreSQL, and ``python -m service`` / ``python -m worker`` subprocesses, each with its own log and
process group. Everything listens on 127.0.0.1 only."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
REDIS_SERVER = shutil.which("redis-server") or "/usr/bin/redis-server"
PG_URL = os.environ.get("PSFA_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
AWS_TEST_ENV = {"AWS_ACCESS_KEY_ID": "testing", "AWS_SECRET_ACCESS_KEY": "testing",
                "AWS_DEFAULT_REGION": "us-east-1"}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(predicate, timeout: float, what: str, interval: float = 0.2, log=None):
    """``predicate()``'s first truthy value within ``timeout`` s; else AssertionError (with ``log()``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}" + (f"\n{log()}" if log else ""))


def base_env(**extra: str) -> dict[str, str]:
    """This process's environment without any PSFA_* setting (but PSFA_SHARED_DATA), plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PSFA_", "AWS_")) or k == "PSFA_SHARED_DATA"}
    env.update(extra)
    return env


@dataclass
class Proc:
    """A subprocess in its own process group, its output in ``log_path``."""

    name: str
    args: list[str]
    env: dict[str, str]
    log_path: Path
    proc: subprocess.Popen | None = None
    _log: object = None

    def start(self) -> Proc:
        self._log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.args, cwd=REPO, env=self.env, stdout=self._log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        assert self.proc is not None
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill9(self) -> None:
        """SIGKILL the whole process group (a crash: no cleanup, pool children included)."""
        if self.proc is None:
            return
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(15)
        if self._log is not None:
            self._log.close()
            self._log = None

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30) -> None:
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill9()
            except ProcessLookupError:
                pass
        if self._log is not None:
            self._log.close()
            self._log = None

    def tail(self, n: int = 4000) -> str:
        try:
            return f"--- {self.name} ({self.log_path.name})\n" + self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return f"--- {self.name}: no log"


def python(name: str, module_args: list[str], env: dict[str, str], log_dir: Path) -> Proc:
    """``python -m <module_args>`` as a :class:`Proc` (not started)."""
    return Proc(name, [sys.executable, "-m", *module_args], env, log_dir / f"{name}.log")


# Redis -------------------------------------------------------------------------------------------------
@dataclass
class RedisServer:
    """A private ``redis-server`` with an append-only file (as deploy/docker-compose.yml runs it), so a
    clean restart keeps the queued messages."""

    folder: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen | None = None

    @property
    def url(self) -> str:
        return f"redis://127.0.0.1:{self.port}/0"

    def start(self) -> RedisServer:
        if not Path(REDIS_SERVER).exists():
            pytest.skip(f"redis-server not found ({REDIS_SERVER})")
        self.folder.mkdir(parents=True, exist_ok=True)
        self.proc = subprocess.Popen(
            [REDIS_SERVER, "--port", str(self.port), "--bind", "127.0.0.1", "--save", "", "--appendonly", "yes",
             "--dir", str(self.folder), "--daemonize", "no", "--logfile", str(self.folder / "redis.log")],
            stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT, start_new_session=True)
        wait_until(self.ping, 20, f"redis-server on port {self.port}", 0.05)
        return self

    def ping(self) -> bool:
        import redis

        try:
            return bool(redis.Redis(port=self.port, socket_connect_timeout=0.5).ping())
        except Exception:  # noqa: BLE001
            return False

    def stop(self, sig: int = signal.SIGTERM) -> None:
        """SIGTERM: a clean shutdown (the append-only file is synced); SIGKILL: a crash."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
            self.proc.wait(20)


# S3 (moto server) ----------------------------------------------------------------------------------------
@dataclass
class MotoS3:
    """moto in server mode: the S3 API over HTTP on a loopback port."""

    log_path: Path
    port: int = field(default_factory=free_port)
    proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def env(self) -> dict[str, str]:
        """The AWS variables boto3 reads (service/storage/s3.py): endpoint and dummy credentials."""
        return {"AWS_ENDPOINT_URL": self.endpoint, **AWS_TEST_ENV}

    def start(self) -> MotoS3:
        try:
            import moto.server  # noqa: F401
        except ImportError:
            pytest.skip("moto[server] is not installed (pip install -e '.[dev]')")
        self.proc = subprocess.Popen([sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(self.port)],
                                     stdout=open(self.log_path, "wb"), stderr=subprocess.STDOUT,
                                     start_new_session=True)

        def up() -> bool:
            try:
                return httpx.get(self.endpoint, timeout=1).status_code < 500
            except httpx.HTTPError:
                return False

        wait_until(up, 60, "moto's S3 server", 0.1)
        return self

    def client(self):
        import boto3

        return boto3.client("s3", endpoint_url=self.endpoint, aws_access_key_id=AWS_TEST_ENV["AWS_ACCESS_KEY_ID"],
                            aws_secret_access_key=AWS_TEST_ENV["AWS_SECRET_ACCESS_KEY"],
                            region_name=AWS_TEST_ENV["AWS_DEFAULT_REGION"])

    def new_bucket(self) -> str:
        name = f"psfa-test-{uuid.uuid4().hex[:10]}"
        self.client().create_bucket(Bucket=name)
        return name

    def keys(self, bucket: str, prefix: str = "") -> list[str]:
        out, token = [], {}
        client = self.client()
        while True:
            r = client.list_objects_v2(Bucket=bucket, Prefix=prefix, **token)
            out += [o["Key"] for o in r.get("Contents", [])]
            if not r.get("IsTruncated"):
                return sorted(out)
            token = {"ContinuationToken": r["NextContinuationToken"]}

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


# slow clients -------------------------------------------------------------------------------------------
def send_slowly(port: int, head: bytes, every_s: float | None, *, filler: bytes = b" ", limit_s: float = 20.0,
                idle_s: float = 0.5) -> tuple[float, bytes]:
    """Send ``head`` (request line, headers, maybe a body start) to 127.0.0.1:``port``, then ``filler``
    every ``every_s`` (None: nothing more) until the server closes or ``limit_s`` passes; returns
    (seconds until closed, everything the server answered)."""
    t0 = time.monotonic()
    got = b""
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(head)
        s.settimeout(every_s or idle_s)
        while time.monotonic() - t0 < limit_s:
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                if every_s is not None:
                    try:
                        s.sendall(filler)
                    except OSError:
                        pass
                continue
            except OSError:
                break
            if not chunk:
                break
            got += chunk
    return time.monotonic() - t0, got


# PostgreSQL ---------------------------------------------------------------------------------------------
@contextmanager
def postgres_schema(prefix: str = "psfa_proc") -> Iterator[str]:
    """A database URL whose connections use a fresh schema of the local PostgreSQL (``PG_URL``; skipped
    when none is reachable); the schema is dropped afterwards."""
    from sqlalchemy import create_engine, text

    from service.registry.db import normalise_url

    try:
        admin = create_engine(normalise_url(PG_URL), isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 2})
        with admin.connect() as c:
            c.execute(text("SELECT 1"))
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"PostgreSQL not reachable at {PG_URL} (set PSFA_TEST_POSTGRES_URL): {type(e).__name__}")
    schema = f"{prefix}_{uuid.uuid4().hex[:8]}"
    with admin.connect() as c:
        c.execute(text(f"CREATE SCHEMA {schema}"))
    try:
        yield f"{PG_URL}?options=-csearch_path%3D{schema}"
    finally:
        with admin.connect() as c:
            c.execute(text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()

