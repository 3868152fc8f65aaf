"""Registry reads the pages need beyond service/registry/queries.py (which also has ``retry_job``).

Every function takes ``tenant_id``: ``None`` means all tenants and is used only by admin pages.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import or_, select

from service.registry.db import Registry
from service.registry.models import TERMINAL, Artifact, Job, JobLog, JobStatus, Recording, StyleVersion, Subject, Tenant
from service.registry.queries import job_select
from service.schemas.jobs import JobEnvelope

PAGE_LOG_LINES = 200


def tenants(registry: Registry) -> list[Tenant]:
    with registry.session() as s:
        return list(s.scalars(select(Tenant).order_by(Tenant.id)))


def subjects(registry: Registry, tenant_id: str | None, limit: int = 200) -> list[dict[str, Any]]:
    """Subjects newest first with their number of style versions."""
    with registry.session() as s:
        q = select(Subject).order_by(Subject.id.desc()).limit(limit)
        if tenant_id is not None:
            q = q.where(Subject.tenant_id == tenant_id)
        rows = list(s.scalars(q))
        counts: dict[str, int] = {}
        if rows:
            for sid in s.scalars(select(StyleVersion.subject_id)
                                 .where(StyleVersion.subject_id.in_([r.id for r in rows]))):
                counts[sid] = counts.get(sid, 0) + 1
        return [{"subject": r, "versions": counts.get(r.id, 0)} for r in rows]


def jobs(registry: Registry, tenant_id: str | None, status: str | None = None, kind: str | None = None,
         subject_id: str | None = None, limit: int = 100, before: str | None = None) -> list[JobEnvelope]:
    """Job envelopes newest first, filtered; ``before`` = only jobs older than that id (ids sort by time)."""
    with registry.session() as s:
        q = job_select(tenant_id, status, kind, subject_id, before).limit(limit)
        return [JobEnvelope.of(j) for j in s.scalars(q)]


def jobs_by_id(registry: Registry, job_ids: list[str], tenant_id: str | None) -> list[JobEnvelope]:
    """Envelopes (with their latest log lines) of the given jobs that exist and belong to the tenant."""
    if not job_ids:
        return []
    with registry.session() as s:
        q = select(Job).where(Job.id.in_([i[:40] for i in job_ids]))
        if tenant_id is not None:
            q = q.where(Job.tenant_id == tenant_id)
        return [JobEnvelope.of(j) for j in s.scalars(q)]


def job_tenants(registry: Registry, job_ids: list[str]) -> dict[str, str]:
    if not job_ids:
        return {}
    with registry.session() as s:
        return dict(s.execute(select(Job.id, Job.tenant_id).where(Job.id.in_(job_ids))).all())


@dataclass
class JobPage:
    job: JobEnvelope
    tenant_id: str
    worker: str | None
    logs: list[JobLog]
    artifacts: list[Artifact]


def job_page(registry: Registry, job_id: str, tenant_id: str | None) -> JobPage | None:
    with registry.session() as s:
        job = s.get(Job, job_id[:40])
        if job is None or (tenant_id is not None and job.tenant_id != tenant_id):
            return None
        logs = list(s.scalars(select(JobLog).where(JobLog.job_id == job.id).order_by(JobLog.id)
                              .limit(PAGE_LOG_LINES)))
        arts = list(s.scalars(select(Artifact).where(Artifact.job_id == job.id,
                                                     Artifact.kind.notin_(("upload-video", "upload-audio")))
                              .order_by(Artifact.id))) if job.status == JobStatus.succeeded.value else []
        return JobPage(JobEnvelope.of(job), job.tenant_id, job.worker, logs, arts)


@dataclass
class SubjectPage:
    subject: Subject
    versions: list[StyleVersion]
    recordings: list[Recording]
    jobs: list[JobEnvelope]
    downloads: list[Artifact]
    uploads: list[Artifact]
    preview: Artifact | None = None
    extra: dict[str, Any] = field(default_factory=dict)


def subject_page(registry: Registry, subject_id: str, tenant_id: str | None) -> SubjectPage | None:
    """A subject with its versions, recordings, jobs and downloadable artifacts (its own and those of
    its succeeded animate jobs); None when absent or another tenant's."""
    with registry.session() as s:
        subject = s.get(Subject, subject_id[:40])
        if subject is None or (tenant_id is not None and subject.tenant_id != tenant_id):
            return None
        versions = list(s.scalars(select(StyleVersion).where(StyleVersion.subject_id == subject.id)
                                  .order_by(StyleVersion.version.desc())))
        recordings = list(s.scalars(select(Recording).where(Recording.subject_id == subject.id)
                                    .order_by(Recording.id)))
        job_rows = list(s.scalars(select(Job).where(Job.subject_id == subject.id).order_by(Job.id.desc())
                                  .limit(100)))
        done = [j.id for j in job_rows if j.status == JobStatus.succeeded.value]
        arts = list(s.scalars(select(Artifact).where(or_(Artifact.subject_id == subject.id,
                                                         Artifact.job_id.in_(done or [""])))
                              .order_by(Artifact.id.desc())))
        current = next((v for v in versions if v.id == subject.current_style_version_id), None)
        current = current or (versions[0] if versions else None)
        preview = None
        if current is not None and current.preview_artifact_id:
            preview = next((a for a in arts if a.id == current.preview_artifact_id), None)
        uploads = [a for a in arts if a.kind in ("upload-video", "upload-audio")]
        downloads = [a for a in arts if a.kind not in ("upload-video", "upload-audio")]
        return SubjectPage(subject, versions, recordings, [JobEnvelope.of(j) for j in job_rows], downloads,
                           uploads, preview)


def is_terminal(status: str) -> bool:
    return status in TERMINAL
