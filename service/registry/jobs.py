"""The job state machine, shared by the API (create, cancel) and the workers (claim, progress, finish).

queued -> running -> succeeded | failed | canceled; queued -> canceled. A running job holds a *lease*
(``lease_until``) that its worker renews; a job whose lease expired lost its worker and is requeued by
any live worker (:func:`requeue_lost`), up to ``max_attempts`` claims, then fails with ``worker-lost``.
All transitions are single conditional UPDATEs, so two workers can never both own a job.
"""

from __future__ import annotations

import datetime as dt
import logging
from dataclasses import dataclass
from typing import Any, cast

from sqlalchemy import CursorResult, func, or_, select, update

from service.domain.problems import problem_body
from service.registry.db import Registry
from service.registry.models import TERMINAL, Job, JobLog, JobStatus, utcnow

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Claim:
    job: Job
    attempt: int


class ClaimRefused(Exception):
    """The job is finished, canceled, or owned by another live worker: the message is a duplicate."""


def add_log(registry: Registry, job_id: str, message: str, level: str = "info") -> None:
    with registry.session() as s:
        s.add(JobLog(job_id=job_id, message=message[:4000], level=level))


def claim(registry: Registry, job_id: str, worker: str, lease_s: float) -> Claim:
    """Take a job for ``worker``: queued jobs, or running jobs whose lease expired (their worker died).

    Raises :class:`ClaimRefused` for duplicates and finished jobs. A claim past ``max_attempts``
    fails the job with ``worker-lost`` and also raises ClaimRefused.
    """
    now = utcnow()
    refused: str | None = None
    with registry.session() as s:  # refusals that change state commit before raising
        job = s.get(Job, job_id)
        if job is None:
            raise ClaimRefused(f"job {job_id} does not exist")
        if job.status in TERMINAL:
            raise ClaimRefused(f"job {job_id} is already {job.status}")
        if job.status == JobStatus.running.value and job.lease_until and job.lease_until > now \
                and job.worker != worker:
            raise ClaimRefused(f"job {job_id} is running on {job.worker}")
        if job.cancel_requested:
            _finish(s, job, JobStatus.canceled, error=problem_body("canceled", "canceled before it started"))
            refused = f"job {job_id} was canceled"
        elif job.attempts >= job.max_attempts:
            _finish(s, job, JobStatus.failed, error=problem_body(
                "worker-lost", f"the worker running this job stopped {job.attempts} times "
                               f"(limit {job.max_attempts}); the job was given up"))
            s.add(JobLog(job_id=job_id, level="error", message="attempt cap reached: job failed"))
            refused = f"job {job_id} reached its attempt cap"
        else:
            prev_attempts = job.attempts
            res = cast(CursorResult, s.execute(
                update(Job)
                .where(Job.id == job_id, Job.attempts == prev_attempts, Job.status.notin_(TERMINAL))
                .values(status=JobStatus.running.value, attempts=prev_attempts + 1, worker=worker,
                        lease_until=now + dt.timedelta(seconds=lease_s),
                        started_at=func.coalesce(Job.started_at, now), updated_at=now)
            ))
            if res.rowcount != 1:
                raise ClaimRefused(f"job {job_id} was claimed concurrently")
            s.add(JobLog(job_id=job_id, message=f"attempt {prev_attempts + 1} started on {worker}"))
    if refused:
        raise ClaimRefused(refused)
    with registry.session() as s:
        job = s.get(Job, job_id)
        assert job is not None
        return Claim(job, prev_attempts + 1)


def renew(registry: Registry, job_id: str, worker: str, lease_s: float, stage: str | None = None,
          percent: float | None = None) -> bool:
    """Extend the lease and write progress. Returns whether cancellation was requested (or the job was
    taken away from this worker)."""
    values: dict[str, Any] = {"lease_until": utcnow() + dt.timedelta(seconds=lease_s), "updated_at": utcnow()}
    if stage is not None:
        values["progress_stage"] = stage[:40]
    if percent is not None:
        values["progress_percent"] = round(float(percent), 2)
    with registry.session() as s:
        res = cast(CursorResult, s.execute(update(Job).where(Job.id == job_id, Job.worker == worker,
                                                             Job.status == JobStatus.running.value).values(**values)))
        if res.rowcount != 1:
            return True
        return bool(s.scalar(select(Job.cancel_requested).where(Job.id == job_id)))


def _finish(s, job: Job, status: JobStatus, output: dict | None = None, error: dict | None = None) -> None:
    job.status = status.value
    job.completed_at = utcnow()
    job.lease_until = None
    if output is not None:
        job.output = output
    if error is not None:
        job.error = error
    if status is JobStatus.succeeded:
        job.progress_percent = 100.0
        job.progress_stage = "done"
    elif status is JobStatus.canceled:
        job.progress_stage = "canceled"
    else:
        job.progress_stage = "failed"


def finish(registry: Registry, job_id: str, worker: str, status: JobStatus, output: dict | None = None,
           error: dict | None = None) -> bool:
    """Move a job this worker owns to a terminal state; False if it no longer owns it."""
    with registry.session() as s:
        job = s.get(Job, job_id)
        if job is None or job.status in TERMINAL or job.worker != worker:
            return False
        _finish(s, job, status, output, error)
        s.add(JobLog(job_id=job_id, level="info" if status is JobStatus.succeeded else "error",
                     message=f"{status.value}" + (f": {error.get('detail', '')}" if error else "")))
        return True


def request_cancel(registry: Registry, job_id: str) -> Job | None:
    """Cancel a queued job at once; flag a running one (its worker stops at the next check)."""
    with registry.session() as s:
        job = s.get(Job, job_id)
        if job is None or job.status in TERMINAL:
            return job
        job.cancel_requested = True
        if job.status == JobStatus.queued.value:
            _finish(s, job, JobStatus.canceled, error=problem_body("canceled", "canceled by the user", status=409))
            s.add(JobLog(job_id=job_id, message="canceled while queued"))
        else:
            s.add(JobLog(job_id=job_id, message="cancellation requested"))
        return job


def find_lost(registry: Registry, limit: int = 20) -> list[Job]:
    """Running jobs whose lease expired (their worker died)."""
    with registry.session() as s:
        return list(s.scalars(select(Job).where(Job.status == JobStatus.running.value,
                                                or_(Job.lease_until.is_(None), Job.lease_until < utcnow()))
                              .limit(limit)))


def mark_requeued(registry: Registry, job: Job) -> bool:
    """Atomically move a lost running job back to queued (exactly one caller wins)."""
    with registry.session() as s:
        res = cast(CursorResult, s.execute(update(Job).where(Job.id == job.id, Job.status == JobStatus.running.value,
                                                             Job.worker == job.worker, Job.attempts == job.attempts)
                                           .values(status=JobStatus.queued.value, worker=None, lease_until=None,
                                                   progress_stage="requeued", updated_at=utcnow())))
        if res.rowcount == 1:
            s.add(JobLog(job_id=job.id, level="warning",
                         message=f"worker {job.worker} was lost during attempt {job.attempts}; requeued"))
            return True
        return False


#: progress stage of a queued job whose message the API could not publish (service.dispatch.UNPUBLISHED)
UNPUBLISHED = "unpublished"


def resend_stale_queued(registry: Registry, older_than_s: float | None, limit: int = 50) -> list[Job]:
    """Queued jobs whose message is missing: those marked ``unpublished`` (the broker was unreachable
    when the API published them) at once, and, when ``older_than_s`` is set, those untouched for that
    long (their message may be lost: the API died between commit and publish, or a worker died between
    receiving and claiming). Each one is touched (so only one janitor resends it per period; an
    unpublished one goes back to stage ``queued``) and returned for publishing again; a duplicate
    message is harmless because claims refuse running and finished jobs."""
    missing = Job.progress_stage == UNPUBLISHED
    if older_than_s:
        missing = or_(missing, Job.updated_at < utcnow() - dt.timedelta(seconds=older_than_s))
    out = []
    with registry.session() as s:
        stale = list(s.scalars(select(Job).where(Job.status == JobStatus.queued.value, missing).limit(limit)))
        for job in stale:
            values: dict[str, Any] = {"updated_at": utcnow()}
            if job.progress_stage == UNPUBLISHED:
                values["progress_stage"] = JobStatus.queued.value
            res = cast(CursorResult, s.execute(update(Job).where(Job.id == job.id, Job.status == JobStatus.queued.value,
                                                                 Job.updated_at == job.updated_at).values(**values)))
            if res.rowcount == 1:
                out.append(job)
    return out
