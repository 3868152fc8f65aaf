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

log = logging.getLogger(__name__)


def beat(registry: Registry, hostname: str, queues: list[str]) -> None:
    with registry.session() as s:
        row = s.get(WorkerHeartbeat, hostname)
        if row is None:
            s.add(WorkerHeartbeat(hostname=hostname, pid=os.getpid(), queues=queues, last_seen=utcnow()))
        else:
            row.last_seen, row.pid, row.queues = utcnow(), os.getpid(), queues


def requeue_lost(registry: Registry, celery, resend_queued_after_s: float | None = None) -> list[str]:
    """Send the jobs of dead workers back to their queue, and publish again queued jobs whose message
    may be lost; returns their ids."""
    out = []
    for job in jobstate.find_lost(registry):
        if jobstate.mark_requeued(registry, job):
            enqueue(celery, job)
            out.append(job.id)
    if resend_queued_after_s:
        for job in jobstate.resend_stale_queued(registry, resend_queued_after_s):
            enqueue(celery, job)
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
        self.registry = Registry(settings.resolved_database_url)
        queues = sorted(worker.app.amqp.queues.consume_from or worker.app.amqp.queues)
        self._stop.clear()

        def loop() -> None:
            while True:
                try:
                    beat(self.registry, worker.hostname, queues)
                    lost = requeue_lost(self.registry, worker.app, settings.queued_resend_s)
                    if lost:
                        log.warning("requeued jobs of lost workers: %s", ", ".join(lost))
                except Exception:  # noqa: BLE001 - keep beating through database hiccups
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
            except Exception:  # noqa: BLE001
                log.warning("could not remove heartbeat row", exc_info=True)
            self.registry.dispose()
