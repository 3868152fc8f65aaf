"""The job envelope as every reader shows it: API answers, webhook payloads and the dashboard."""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from service.registry.models import Job, JobLog
from service.schemas.jobs import JobEnvelope

#: how many of a job's latest log lines its envelope carries
ENVELOPE_LOG_LINES = 20


def render_job(s: Session, job: Job) -> JobEnvelope:
    """The envelope with the job's latest log lines (one narrow query: messages only)."""
    lines = list(s.scalars(select(JobLog.message).where(JobLog.job_id == job.id).order_by(JobLog.id.desc())
                           .limit(ENVELOPE_LOG_LINES)))
    return JobEnvelope.of(job, list(reversed(lines)))
