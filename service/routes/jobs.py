"""``/v1/jobs``: list (filters, cursor pagination), show, cancel, retry, logs."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, Header, Query, Response
from sqlalchemy import select

from service import poll
from service.auth import Principal, require
from service.deps import get_celery, get_registry
from service.dispatch import enqueue
from service.domain.envelopes import render_job
from service.domain.problems import Problem
from service.registry.jobs import request_cancel
from service.registry.models import TERMINAL, Job, JobLog
from service.registry.queries import job_select
from service.registry.queries import retry_job as retry_registry_job
from service.routes.common import scoped_get
from service.schemas.common import PROBLEM_RESPONSES
from service.schemas.jobs import JobEnvelope, JobList, JobLogs, JobStatusName, LogEntry

router = APIRouter(prefix="/v1/jobs", tags=["jobs"], responses=PROBLEM_RESPONSES)


@router.get("", operation_id="listJobs", response_model=JobList)
def list_jobs(
    principal: Principal = Depends(require("read")), registry=Depends(get_registry),
    status: Annotated[JobStatusName | None, Query()] = None,
    kind: Annotated[Literal["enroll", "animate"] | None, Query()] = None,
    subject_id: Annotated[str | None, Query(max_length=40)] = None,
    tenant_id: Annotated[str | None, Query(max_length=40, description="Admin keys only: one tenant")] = None,
    cursor: Annotated[str | None, Query(max_length=40, description="`next_cursor` of the previous page")] = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
) -> JobList:
    """Jobs newest first. Admin keys see every tenant (or one with ``tenant_id``); other keys their own."""
    with registry.session() as s:
        scope = principal.tenant_id if not principal.is_admin else (tenant_id or None)
        q = job_select(scope, status, kind, subject_id, before=cursor)
        rows = list(s.scalars(q.limit(limit + 1)))
        more = len(rows) > limit
        rows = rows[:limit]
        return JobList(items=[render_job(s, j) for j in rows], next_cursor=rows[-1].id if more else None)


@router.get("/{job_id}", operation_id="getJob", response_model=JobEnvelope,
            responses={304: {"description": "Not modified: the job is still as the `If-None-Match` tag says"}})
def get_job(job_id: str, response: Response, principal: Principal = Depends(require("read")),
            registry=Depends(get_registry),
            if_none_match: Annotated[str | None, Header(description="`ETag` of an earlier answer: 304 while "
                                                                    "the job is unchanged")] = None) -> Any:
    """The job envelope with ``progress{stage, percent}``, output (artifact URLs) or error (problem), and
    an ``ETag``; with ``If-None-Match`` and an unchanged job, 304 without a body (cheap polling: see
    docs/api.md)."""
    with registry.engine.connect() as conn:
        row = poll.read_job(conn, job_id)
        if not poll.visible(row, principal):
            raise Problem("not-found", f"no job {job_id!r}")
        tag = poll.etag(row)
        if poll.not_modified(if_none_match, tag):
            return Response(status_code=304, headers={"ETag": tag})
        response.headers["ETag"] = tag
        return JobEnvelope.of(row, poll.log_lines(conn, job_id))


@router.post("/{job_id}/cancel", operation_id="cancelJob", response_model=JobEnvelope, status_code=202,
             responses={409: PROBLEM_RESPONSES[422] | {"description": "Already finished"}})
def cancel_job(job_id: str, principal: Principal = Depends(require("write")),
               registry=Depends(get_registry)) -> JobEnvelope:
    """Cancel: a queued job at once, a running job at its next stage or progress check. Idempotent for
    jobs already canceled; 409 for jobs that succeeded or failed."""
    with registry.session() as s:
        job = scoped_get(s, Job, job_id, principal, "job")
        if job.status in TERMINAL and job.status != "canceled":
            raise Problem("job-not-cancelable", f"job {job_id} already {job.status}")
    request_cancel(registry, job_id)
    with registry.session() as s:
        return render_job(s, s.get(Job, job_id))


@router.post("/{job_id}/retry", operation_id="retryJob", response_model=JobEnvelope, status_code=202,
             responses={409: PROBLEM_RESPONSES[422] | {"description": "Not failed or canceled, or already retried"}})
def retry_job(job_id: str, principal: Principal = Depends(require("write")), registry=Depends(get_registry),
              celery=Depends(get_celery)) -> JobEnvelope:
    """Retry a failed or canceled job as a new queued job with the same input (plus ``retry_of``); the old
    job stays as it was. 409 for jobs that are queued, running or succeeded, or whose retry is unfinished."""
    job = retry_registry_job(registry, job_id, None if principal.is_admin else principal.tenant_id)
    enqueue(celery, job, registry)
    with registry.session() as s:
        return render_job(s, job)


@router.get("/{job_id}/logs", operation_id="getJobLogs", response_model=JobLogs)
def job_logs(job_id: str, principal: Principal = Depends(require("read")), registry=Depends(get_registry),
             limit: Annotated[int, Query(ge=1, le=5000)] = 1000) -> JobLogs:
    """All log lines of a job (attempts, stages, warnings, the final error)."""
    with registry.session() as s:
        scoped_get(s, Job, job_id, principal, "job")
        rows = s.scalars(select(JobLog).where(JobLog.job_id == job_id).order_by(JobLog.id).limit(limit))
        return JobLogs(job_id=job_id, items=[LogEntry(ts=r.ts, level=r.level, message=r.message) for r in rows])
