"""Registry queries the API, the dashboard and the health check share, and the one retry action
(:func:`retry_job`). ``tenant_id=None`` = all tenants (admin views only)."""

from __future__ import annotations

import datetime as dt
from typing import Any

from sqlalchemy import Select, func, select

from service.domain.problems import Problem
from service.domain.routing import QUEUES
from service.registry.db import Registry
from service.registry.ids import new_id
from service.registry.models import (
    TERMINAL,
    Job,
    JobLog,
    JobStatus,
    StyleVersion,
    Subject,
    SubjectStatus,
    WorkerHeartbeat,
    utcnow,
)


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
        out = dict.fromkeys(QUEUES, 0)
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


def retry_job(registry: Registry, job_id: str, tenant_id: str | None = None) -> Job:
    """A new job with the input of a failed or canceled one (the old job stays as it was, for the record).

    ``tenant_id``: only that tenant's jobs; another tenant's job is reported exactly like an unknown one
    (``not-found``), so ids are not disclosed. ``None`` = any tenant (admins). Retrying an enrollment puts
    its subject back to ``enrolling``. Raises Problem ``not-found`` for unknown jobs and ``conflict`` for
    jobs that are not finished unsuccessfully, whose subject or style version was deleted, or whose
    previous retry is not finished.
    """
    with registry.session() as s:
        old = s.get(Job, job_id[:40])
        if old is None or (tenant_id is not None and old.tenant_id != tenant_id):
            raise Problem("not-found", f"no job {job_id!r}")
        if old.status not in (JobStatus.failed.value, JobStatus.canceled.value):
            raise Problem("conflict", f"job {old.id} is {old.status}; only failed or canceled jobs can be retried")
        subject = s.get(Subject, old.subject_id) if old.subject_id else None
        if old.subject_id and subject is None:
            raise Problem("conflict", f"the subject {old.subject_id} of job {old.id} was deleted")
        if old.style_version_id and s.get(StyleVersion, old.style_version_id) is None:
            raise Problem("conflict", f"the style version {old.style_version_id} of job {old.id} was deleted")
        pending = s.scalars(select(Job).where(Job.subject_id == old.subject_id, Job.status.notin_(TERMINAL)))
        if any((j.input or {}).get("retry_of") == old.id for j in pending):
            raise Problem("conflict", f"job {old.id} was already retried and the retry is not finished")
        new = Job(id=new_id("job"), tenant_id=old.tenant_id, kind=old.kind, subject_id=old.subject_id,
                  style_version_id=old.style_version_id, input={**(old.input or {}), "retry_of": old.id},
                  queue=old.queue, max_attempts=old.max_attempts, webhook_url=old.webhook_url)
        s.add(new)
        if old.kind == "enroll" and subject is not None and subject.status == SubjectStatus.failed.value:
            subject.status = SubjectStatus.enrolling.value
            subject.error = None
        s.flush()
        s.add(JobLog(job_id=new.id, message=f"retry of {old.id}"))
        s.add(JobLog(job_id=old.id, message=f"retried as {new.id}"))
    with registry.session() as s:
        return s.get_one(Job, new.id)
