"""A real service for the benchmarks: ``python -m service`` of any tree on a fresh data dir, as
``make up`` starts it, with a tenant key and one ready subject whose style version is the shipped base
checkpoint (used by service/bench_latency.py and service/bench_stream.py)."""

from __future__ import annotations

import logging
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PSFA_SHARED_DATA", REPO.parent / "shared" / "data"))

#: rows of a tenant key and a ready subject on the shipped base, run with the tree's own code
_SEED = r"""
import json, shutil, sys
from pathlib import Path
from psfa.pipeline import default_base_model
from psfa.settings import Settings
from service.registry.db import Registry
from service.registry.models import StyleVersion, Subject
settings = Settings()
base = default_base_model()
dim = int(json.loads((base / "config.json").read_text())["model"]["decomposition"]["style_dim"])
shutil.copytree(base, settings.data_dir / "artifacts" / "styles" / "base")
reg = Registry(settings.resolved_database_url)
with reg.session() as s:
    s.add(Subject(id="sub_latency", tenant_id="bench", name="base", status="ready",
                  current_style_version_id="sty_latency"))
    s.flush()
    s.add(StyleVersion(id="sty_latency", tenant_id="bench", subject_id="sub_latency", version=1,
                       code=[0.0] * dim, checkpoint_key="styles/base"))
reg.dispose()
"""


def free_port() -> int:
    """A loopback TCP port nobody listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop_group(proc: subprocess.Popen, timeout: float) -> None:
    """SIGINT to the process group of ``proc`` (started with ``start_new_session``), SIGKILL after ``timeout`` s."""
    import signal

    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)


def _plain_uvicorn_shim(folder: Path) -> Path:
    """A folder whose ``httptools`` and ``uvloop`` fail to import: uvicorn as deployed before they
    were dependencies (plain asyncio and h11)."""
    for name in ("httptools", "uvloop"):
        (folder / name).mkdir(parents=True, exist_ok=True)
        (folder / name / "__init__.py").write_text("raise ImportError('hidden by service.bench_service')\n")
    return folder


def health_is_warm(health: dict | None) -> bool | None:
    """From a ``GET /v1/health`` body: True when every worker's models and the API's fast path (where
    enabled) are loaded, False while any is warming, None for a service that does not report it."""
    h = health or {}
    models = (h.get("checks", {}).get("workers", {}) or {}).get("models")
    if models is None and "fast_path" not in h:
        return None
    fast = h.get("fast_path") or {}
    return bool(models and all(m == "warm" for m in models.values()) and (not fast.get("enabled") or fast.get("warm")))


@dataclass
class Service:
    """``python -m service`` of the tree ``root`` on a fresh data dir, as ``make up`` starts it."""

    name: str
    root: Path
    work: Path
    hide_fast_uvicorn: bool = False
    env: dict = field(default_factory=dict)

    def start(self) -> None:
        self.data = self.work / "data"
        self.data.mkdir(parents=True)
        self.port = free_port()
        env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_") or k == "PSFA_SHARED_DATA"}
        path = [str(self.root)] + ([str(_plain_uvicorn_shim(self.work / "shim"))] if self.hide_fast_uvicorn else [])
        env.update({"PSFA_DATA_DIR": str(self.data), "PSFA_PORT": str(self.port), "PSFA_BOOTSTRAP_DEV_KEYS": "false",
                    "PYTHONPATH": os.pathsep.join(path)})
        env.update(self.env)
        self.environ = env
        self.key = subprocess.run([sys.executable, "-m", "service", "create-key", "--tenant", "bench"],
                                  cwd=self.root, env=env, capture_output=True, text=True, check=True).stdout.strip()
        subprocess.run([sys.executable, "-c", _SEED], cwd=self.root, env=env, check=True)
        self.log = open(self.work / "service.log", "wb")
        self.t_start = time.perf_counter()
        self.proc = subprocess.Popen([sys.executable, "-m", "service"], cwd=self.root, env=env, stdout=self.log,
                                     stderr=subprocess.STDOUT, start_new_session=True)
        self.url = f"http://127.0.0.1:{self.port}"
        self.headers = {"Authorization": f"Bearer {self.key}"}

    def health(self) -> dict | None:
        import httpx

        try:
            return httpx.get(self.url + "/v1/health", timeout=5).json()
        except (httpx.HTTPError, ValueError):
            return None

    def is_ready(self) -> bool:
        """One look at ``/v1/health/ready`` (200: a worker heartbeat); raises when the service exited."""
        import httpx

        if self.proc.poll() is not None:
            raise RuntimeError(f"{self.name}: the service exited: {self.tail()}")
        try:
            return httpx.get(self.url + "/v1/health/ready", timeout=5).status_code == 200
        except httpx.HTTPError:
            return False

    def is_warm(self) -> bool | None:
        """One look at the health: True when the worker and the fast path are warm, None for a
        service that does not report it (a tree from before warm workers)."""
        return health_is_warm(self.health())

    def since_start(self) -> float:
        return round(time.perf_counter() - self.t_start, 2)

    def wait_ready(self, timeout: float = 180) -> float:
        """Seconds from start until :meth:`is_ready`."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.is_ready():
                return self.since_start()
            time.sleep(0.2)
        raise RuntimeError(f"{self.name}: not ready in {timeout} s: {self.tail()}")

    def wait_warm(self, timeout: float = 180) -> float | None:
        """Seconds from start until :meth:`is_warm` (None: not reported, or not warm in ``timeout``)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            warm = self.is_warm()
            if warm is None:
                return None
            if warm:
                return self.since_start()
            time.sleep(0.2)
        return None

    def tail(self) -> str:
        return (self.work / "service.log").read_text(errors="replace")[-3000:]

    def stop(self) -> None:
        stop_group(self.proc, 40)
        self.log.close()


def wait_all(services: list[Service], timeout: float = 180) -> dict[str, tuple[float, float | None]]:
    """``{name: (ready_s, warm_s)}``: the services started together, each looked at in turn, so each
    one's times are its own (waiting for one in full first would add its wait to the next one's);
    ``warm_s`` None where a service does not report warmth or was not warm within ``timeout``."""
    ready: dict[str, float] = {}
    warm: dict[str, float | None] = {}
    deadline = time.monotonic() + timeout
    while len(warm) < len(services) and time.monotonic() < deadline:
        for svc in services:
            if svc.name not in ready and svc.is_ready():
                ready[svc.name] = svc.since_start()
            if svc.name in ready and svc.name not in warm:
                state = svc.is_warm()
                if state is None or state:
                    warm[svc.name] = svc.since_start() if state else None
        time.sleep(0.1)
    missing = [svc for svc in services if svc.name not in ready]
    if missing:
        raise RuntimeError(f"{missing[0].name}: not ready in {timeout} s: {missing[0].tail()}")
    return {svc.name: (ready[svc.name], warm.get(svc.name)) for svc in services}
