"""Sending jobs to the workers, by the task and queue of their kind (service/domain/routing.py).

A job is committed to the registry before its message is published. When the broker cannot be reached
(Redis restarting, a network blip) :func:`enqueue` with a ``registry`` does not fail the request: it
marks the job's progress stage ``unpublished`` (a queued job whose message is not on the broker yet)
and the next worker heartbeat publishes it again (``service.registry.jobs.resend_stale_queued``), once
the broker answers. A duplicate message is harmless: claims refuse running and finished jobs.
"""

from __future__ import annotations

import logging
from typing import cast

from celery import Celery
from kombu.exceptions import KombuError
from sqlalchemy import CursorResult, update

from service.domain.routing import task_for_kind
from service.registry.db import Registry
from service.registry.jobs import UNPUBLISHED
from service.registry.models import Job, JobLog, JobStatus, utcnow

log = logging.getLogger(__name__)

def broker_errors(celery: Celery) -> tuple[type[BaseException], ...]:
    """What publishing raises when the broker is unreachable: kombu's errors, OS-level connection
    errors and the transport's own connection errors (redis-py's ``ConnectionError`` ...)."""
    try:
        transport_errors = tuple(celery.connection_for_write().connection_errors)
    except Exception:  # noqa: BLE001 - building the (lazy) connection object must not hide the real error
        transport_errors = ()
    return (KombuError, OSError, *transport_errors)


def enqueue(celery: Celery, job: Job, registry: Registry | None = None) -> bool:
    """Publish the job's task (the task takes only the job id). Returns whether it was published.

    Without ``registry`` a broker error propagates. With it, the error is logged, the job is marked
    ``unpublished`` (it stays ``queued``) and False is returned: the worker janitor publishes it later."""
    # kombu's redis transport, publishing on a connection that a broker restart tore down, raises
    # AttributeError ('NoneType' object has no attribute 'client'): the message was not sent either
    unsent: tuple[type[BaseException], ...] = (*broker_errors(celery), AttributeError)
    try:
        celery.send_task(task_for_kind(job.kind), args=[job.id], queue=job.queue)
    except unsent as e:
        if registry is None:
            raise
        log.warning("broker unreachable: %s job %s stays queued, to be published again (%s: %s)",
                    job.kind, job.id, type(e).__name__, e)
        mark_unpublished(registry, job.id, f"{type(e).__name__}: {e}")
        return False
    log.info("enqueued %s job %s on %s", job.kind, job.id, job.queue)
    return True


def mark_unpublished(registry: Registry, job_id: str, reason: str) -> None:
    """Flag a still-queued job as not on the broker (``progress.stage`` ``unpublished``) and log why."""
    with registry.session() as s:
        res = cast(CursorResult, s.execute(update(Job).where(Job.id == job_id, Job.status == JobStatus.queued.value)
                                           .values(progress_stage=UNPUBLISHED, updated_at=utcnow())))
        if res.rowcount == 1:
            s.add(JobLog(job_id=job_id, level="warning",
                         message=f"the broker could not be reached ({reason[:300]}); the job stays queued "
                                 "and is published again when it answers"))
