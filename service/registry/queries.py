"""Read-only registry queries for the dashboard and the health check. ``tenant_id=None`` = all tenants
(admin views only)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Select, func, select

from service.registry.db import Registry
from service.registry.models import Job, JobStatus, Subject, WorkerHeartbeat, utcnow


def job_select(tenant_id: str | None = None, status: str | None = None, kind: str | None = None,
               subject_id: str | None = None, before: str | None = None) -> Select:
    """Jobs newest first with optional filters; ``before`` keeps only older jobs (ids sort by time).
    The one place the API's job list and the dashboard tables build their query."""
    q = select(Job).order_by(Job.id.desc())
    if tenant_id is not None:
        q = q.where(Job.tenant_id == tenant_id)
    if status:
        q = q.where(Job.status == status)
    if kind:
        q = q.where(Job.kind == kind)
    if subject_id:
        q = q.where(Job.subject_id == subject_id)
    if before:
        q = q.where(Job.id < before)
    return q


def jobs_by_status(registry: Registry, status: str | None = None, tenant_id: str | None = None,
                   kind: str | None = None, limit: int = 50) -> list[Job]:
    with registry.session() as s:
        return list(s.scalars(job_select(tenant_id or None, status, kind).limit(limit)))


def status_counts(registry: Registry, tenant_id: str | None = None) -> dict[str, int]:
    with registry.session() as s:
        q = select(Job.status, func.count()).group_by(Job.status)
        if tenant_id:
            q = q.where(Job.tenant_id == tenant_id)
        counts = {st.value: 0 for st in JobStatus}
        counts.update({k: int(v) for k, v in s.execute(q)})
        return counts


def queue_lengths(registry: Registry) -> dict[str, int]:
    """Queued jobs per Celery queue, from the registry (independent of the broker)."""
    with registry.session() as s:
        rows = s.execute(select(Job.queue, func.count()).where(Job.status == JobStatus.queued.value)
                         .group_by(Job.queue))
        out = {"cpu": 0, "train": 0}
        out.update({k: int(v) for k, v in rows})
        return out


def live_workers(registry: Registry, within_s: float = 30.0) -> list[WorkerHeartbeat]:
    """Workers whose heartbeat is younger than ``within_s``."""
    cutoff = utcnow() - dt.timedelta(seconds=within_s)
    with registry.session() as s:
        return list(s.scalars(select(WorkerHeartbeat).where(WorkerHeartbeat.last_seen >= cutoff)
                              .order_by(WorkerHeartbeat.hostname)))


def recent_failures(registry: Registry, limit: int = 20, tenant_id: str | None = None) -> list[Job]:
    return jobs_by_status(registry, JobStatus.failed.value, tenant_id=tenant_id, limit=limit)


def subjects_overview(registry: Registry, tenant_id: str | None = None, limit: int = 100) -> list[Subject]:
    with registry.session() as s:
        q = select(Subject).order_by(Subject.id.desc()).limit(limit)
        if tenant_id:
            q = q.where(Subject.tenant_id == tenant_id)
        return list(s.scalars(q))


def summary(registry: Registry, tenant_id: str | None = None) -> dict[str, Any]:
    """One dict with everything the dashboard's overview shows."""
    return {
        "jobs": status_counts(registry, tenant_id),
        "queues": queue_lengths(registry),
        "workers": [{"hostname": w.hostname, "pid": w.pid, "queues": w.queues, "last_seen": w.last_seen.isoformat(),
                     "current_job_id": w.current_job_id} for w in live_workers(registry)],
    }
