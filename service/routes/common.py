"""Helpers the resource routers share: tenant-scoped lookups, pagination and job rendering."""

from __future__ import annotations

from typing import TypeVar

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.auth import Principal
from service.problems import Problem
from service.registry.models import Base, Job, JobLog
from service.schemas.jobs import JobEnvelope

T = TypeVar("T", bound=Base)
ENVELOPE_LOG_LINES = 20


def scoped_get(s: Session, model: type[T], obj_id: str, principal: Principal, what: str) -> T:
    """The row if it exists *and* belongs to the caller's tenant (admins: any); else 404 (never 403, so
    ids of other tenants are not disclosed)."""
    row = s.get(model, obj_id) if len(obj_id) <= 40 else None
    if row is None or (not principal.is_admin and getattr(row, "tenant_id") != principal.tenant_id):  # noqa: B009 - not on Base (the bound of T)
        raise Problem("not-found", f"no {what} {obj_id!r}")
    return row


def render_job(s: Session, job: Job) -> JobEnvelope:
    """The envelope with the job's latest log lines (one narrow query: messages only)."""
    lines = list(s.scalars(select(JobLog.message).where(JobLog.job_id == job.id).order_by(JobLog.id.desc())
                           .limit(ENVELOPE_LOG_LINES)))
    return JobEnvelope.of(job, list(reversed(lines)))
