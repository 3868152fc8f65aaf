"""A worker bootstep: writes this worker's heartbeat to the registry and requeues the jobs of lost
workers (expired leases), so recovery does not depend on the broker redelivering messages."""

from __future__ import annotations

import logging
import os
import threading

from celery import bootsteps
from sqlalchemy import delete

from service.dispatch import enqueue
from service.registry import jobs as jobstate
from service.registry.db import Registry
from service.registry.models import WorkerHeartbeat, utcnow
from worker import warm

log = logging.getLogger(__name__)


def beat(registry: Registry, hostname: str, queues: list[str], pool_pids: set[int] | None = None) -> None:
    """Write this worker's heartbeat. The pool processes' warm states (``state``, worker/warm.py) of an
    earlier worker of the same name are dropped, and those of pool processes not in ``pool_pids``."""
    with registry.session() as s:
        row = s.get(WorkerHeartbeat, hostname)
        if row is None:
            s.add(WorkerHeartbeat(hostname=hostname, pid=os.getpid(), queues=queues, last_seen=utcnow()))
        else:
            if row.pid != os.getpid():
                row.state = None
            elif row.state and warm.prune(row.state, pool_pids) != row.state:
                row.state = warm.prune(row.state, pool_pids)
            row.last_seen, row.pid, row.queues = utcnow(), os.getpid(), queues


def pool_pids(worker) -> set[int] | None:
    """The pids of a prefork worker's pool processes (None for other pools or when unknown)."""
    try:
        pids = worker.pool.info.get("processes")
    except Exception:  # noqa: BLE001 - solo / threads pools, or a pool still starting
        return None
    return {int(p) for p in pids} if pids else None


def requeue_lost(registry: Registry, celery, resend_queued_after_s: float | None = None) -> list[str]:
    """Send the jobs of dead workers back to their queue, and publish again queued jobs whose message
    is missing (marked ``unpublished`` by an API that could not reach the broker, or, with
    ``resend_queued_after_s``, untouched that long); returns their ids."""
    out = []
    for job in jobstate.find_lost(registry):
        if jobstate.mark_requeued(registry, job):
            enqueue(celery, job, registry)  # broker down: marked unpublished, sent again next beat
            out.append(job.id)
    for job in jobstate.resend_stale_queued(registry, resend_queued_after_s):
        enqueue(celery, job, registry)
        out.append(job.id)
    return out


class HeartbeatStep(bootsteps.StartStopStep):
    requires = {"celery.worker.components:Pool"}

    def __init__(self, worker, **kwargs) -> None:
        self.worker = worker
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.registry: Registry | None = None

    def start(self, worker) -> None:
        settings = worker.app.psfa_settings
        registry = self.registry = Registry(settings.resolved_database_url)
        queues = sorted(worker.app.amqp.queues.consume_from or worker.app.amqp.queues)
        self._stop.clear()

        def loop() -> None:
            while True:
                try:
                    beat(registry, worker.hostname, queues, pool_pids(worker))
                    lost = requeue_lost(registry, worker.app, settings.queued_resend_s)
                    if lost:
                        log.warning("requeued jobs of lost workers or published missing messages: %s",
                                    ", ".join(lost))
                except Exception:  # keep beating through database hiccups
                    log.warning("heartbeat failed", exc_info=True)
                if self._stop.wait(settings.worker_heartbeat_s):
                    return

        self._thread = threading.Thread(target=loop, name="psfa-heartbeat", daemon=True)
        self._thread.start()

    def stop(self, worker) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        if self.registry is not None:
            try:
                with self.registry.session() as s:
                    s.execute(delete(WorkerHeartbeat).where(WorkerHeartbeat.hostname == worker.hostname))
            except Exception:
                log.warning("could not remove heartbeat row", exc_info=True)
            self.registry.dispose()
