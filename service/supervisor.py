"""Supervision of the embedded worker that ``python -m service`` (``make up``) starts.

A thread in the API process owns the worker subprocess: when it exits while the service runs (a crash,
an OOM kill, ``kill -9``) the thread kills what is left of its process group (orphaned pool children),
expires the leases of the jobs it was running (so the next heartbeat of a worker requeues them, or fails
them with ``worker-lost`` at the attempt cap, at once rather than after ``job_lease_s``), logs the exit
and starts a new worker after an exponential backoff: ``backoff_min_s`` doubling up to
``backoff_max_s``, back to ``backoff_min_s`` once a worker stayed up ``stable_after_s``.

Its state (:meth:`WorkerSupervisor.status`) is shown by ``GET /v1/health`` and on the admin overview
(``app.state.worker_supervisor``). With several API processes (``PSFA_API_WORKERS``) the supervisor
lives in the parent, which serves no request: it also writes its state to ``state_file`` on every
change, and each API process reads it from there (:class:`SupervisorStateFile`).
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from sqlalchemy import select, update

from service.registry.db import Registry
from service.registry.models import Job, JobLog, JobStatus, WorkerHeartbeat, utcnow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SupervisorState:
    """What the health endpoint and the dashboard show. ``last_exit_code`` is the worker's exit status,
    negative for a signal (``-9``: SIGKILL), None before any exit."""

    state: str = "starting"
    """``starting``, ``running``, ``restarting`` (waiting out the backoff) or ``stopped``."""
    pid: int | None = None
    restarts: int = 0
    last_exit_code: int | None = None
    last_exit_at: str | None = None
    backoff_s: float = 0.0
    """The wait before the next start while ``restarting``."""


def next_backoff(previous_s: float, uptime_s: float, min_s: float, max_s: float, stable_after_s: float) -> float:
    """The wait before restarting a worker that ran ``uptime_s`` after the last wait ``previous_s``
    (0 before the first restart): ``min_s`` after a stable run, else double the last wait, at most
    ``max_s``."""
    if previous_s <= 0 or uptime_s >= stable_after_s:
        return min_s
    return min(max_s, previous_s * 2)


def expire_leases_of(registry: Registry, worker_pid: int) -> list[str]:
    """Expire the leases of the running jobs of the dead worker whose main process was ``worker_pid``
    (found through its heartbeat row; its pool children claim jobs as ``<nodename>:<child pid>``).
    Returns the job ids. The first heartbeat of a live worker then requeues them."""
    with registry.session() as s:
        nodes = list(s.scalars(select(WorkerHeartbeat.hostname).where(WorkerHeartbeat.pid == worker_pid)))
        ids: list[str] = []
        for node in nodes:
            ids += list(s.scalars(select(Job.id).where(Job.status == JobStatus.running.value,
                                                       Job.worker.like(f"{node}:%"))))
        if ids:
            s.execute(update(Job).where(Job.id.in_(ids), Job.status == JobStatus.running.value)
                      .values(lease_until=utcnow(), updated_at=utcnow()))
            for job_id in ids:
                s.add(JobLog(job_id=job_id, level="warning",
                             message=f"the embedded worker (pid {worker_pid}) died; its lease was expired"))
    return ids


def write_state_file(path: Path, state: dict) -> None:
    """Write the supervisor's state for the API processes, atomically, with this (their parent's) pid."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"owner_pid": os.getpid(), "state": state}))
        os.replace(tmp, path)
    except OSError:
        log.warning("could not write the supervisor state to %s", path, exc_info=True)


class SupervisorStateFile:
    """The supervisor's state as an API process sees it (``status()`` as :class:`WorkerSupervisor`'s):
    read from the file its parent writes; ``unknown`` while the file is missing or another process's."""

    def __init__(self, path: Path, owner_pid: int) -> None:
        self.path = path
        self.owner_pid = owner_pid

    def status(self) -> dict:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            data = None
        if not isinstance(data, dict) or data.get("owner_pid") != self.owner_pid:
            return asdict(replace(SupervisorState(), state="unknown"))
        return dict(data["state"])


def kill_group(proc: subprocess.Popen) -> None:
    """SIGKILL what is left of a dead worker's process group (it was started in its own session)."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def stop_process(proc: subprocess.Popen, timeout: float = 20.0) -> None:
    """Warm shutdown (SIGTERM: the running task finishes or is requeued on restart), SIGKILL after
    ``timeout``."""
    if proc.poll() is not None:
        return
    log.info("stopping the worker (pid %d)", proc.pid)
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class WorkerSupervisor:
    """Keeps one worker subprocess running. ``spawn`` starts it (in its own session); ``on_exit(pid)``
    is called after an unexpected exit, before the restart."""

    def __init__(self, spawn: Callable[[], subprocess.Popen], on_exit: Callable[[int], object] | None = None,
                 backoff_min_s: float = 1.0, backoff_max_s: float = 30.0, stable_after_s: float = 60.0,
                 stop_timeout_s: float = 20.0, poll_s: float = 0.2, state_file: Path | None = None) -> None:
        self.spawn = spawn
        self.on_exit = on_exit
        self.backoff_min_s = backoff_min_s
        self.backoff_max_s = backoff_max_s
        self.stable_after_s = stable_after_s
        self.stop_timeout_s = stop_timeout_s
        self.poll_s = poll_s
        self.state_file = state_file
        self._state = SupervisorState()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # public ----------------------------------------------------------------------------------
    def start(self) -> None:
        """Start the worker and the supervising thread. The worker is spawned by that thread, which
        lives as long as the worker should (``PR_SET_PDEATHSIG`` is tied to the forking thread)."""
        self._thread = threading.Thread(target=self._run, name="psfa-worker-supervisor", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop supervising and stop the worker (warm shutdown)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(self.stop_timeout_s + 10)

    def status(self) -> dict:
        """A JSON-ready copy of the current :class:`SupervisorState`."""
        with self._lock:
            return asdict(self._state)

    # the thread ------------------------------------------------------------------------------
    def _set(self, **changes) -> None:
        with self._lock:
            self._state = replace(self._state, **changes)
            state = asdict(self._state)
        if self.state_file is not None:
            write_state_file(self.state_file, state)

    def _run(self) -> None:
        backoff = 0.0
        while not self._stop.is_set():
            started = time.monotonic()
            proc = self._start_one()
            code = self._wait(proc) if proc is not None else None
            if self._stop.is_set():
                if proc is not None:
                    stop_process(proc, self.stop_timeout_s)
                break
            uptime = time.monotonic() - started
            if proc is not None:
                kill_group(proc)
                self._after_exit(proc.pid)
            backoff = next_backoff(backoff, uptime, self.backoff_min_s, self.backoff_max_s, self.stable_after_s)
            restarts = self.status()["restarts"] + 1
            self._set(state="restarting", pid=None, last_exit_code=code, backoff_s=backoff,
                      last_exit_at=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"))
            log.warning("the embedded worker (pid %s) exited with code %s after %.1f s; restart %d in %.1f s",
                        proc.pid if proc is not None else "-", code, uptime, restarts, backoff)
            if self._stop.wait(backoff):
                break
            self._set(restarts=restarts)
        self._set(state="stopped", pid=None, backoff_s=0.0)

    def _start_one(self) -> subprocess.Popen | None:
        try:
            proc = self.spawn()
        except OSError:
            log.exception("could not start the embedded worker")
            return None
        self._set(state="running", pid=proc.pid, backoff_s=0.0)
        log.info("embedded worker running (pid %d)", proc.pid)
        return proc

    def _wait(self, proc: subprocess.Popen) -> int | None:
        """The worker's exit code, or None when the supervisor is asked to stop first."""
        while not self._stop.is_set():
            code = proc.poll()
            if code is not None:
                return code
            self._stop.wait(self.poll_s)
        return None

    def _after_exit(self, pid: int) -> None:
        if self.on_exit is None:
            return
        try:
            self.on_exit(pid)
        except Exception:  # recovery is best effort; the leases expire on their own anyway
            log.warning("after-exit hook for worker pid %d failed", pid, exc_info=True)
