"""``/v1/subjects``: upload a video to enroll a person, list, show and delete subjects."""

from __future__ import annotations

import logging
from typing import Annotated

from fastapi import APIRouter, Depends, File, Form, Header, Query, Response, UploadFile, status
from sqlalchemy import select

from psfa.errors import InputMediaError
from service import idempotency
from service.auth import Principal, require
from service.deps import get_celery, get_registry, get_settings, get_storage
from service.dispatch import enqueue
from service.domain.envelopes import render_job
from service.domain.jobs import enroll_job
from service.domain.keys import subject_prefix, subject_upload_key
from service.domain.problems import Problem
from service.domain.records import stored_artifact
from service.media import check_video
from service.registry.ids import new_id
from service.registry.jobs import request_cancel
from service.registry.models import Artifact, Job, JobStatus, Recording, StyleVersion, Subject
from service.routes.common import scoped_get
from service.schemas.common import PROBLEM_RESPONSES
from service.schemas.subjects import Preset, SubjectCreated, SubjectList, SubjectOut
from service.uploads import content_type_for, extension_for, spool
from service.webhooks import check_webhook_url

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/subjects", tags=["subjects"], responses=PROBLEM_RESPONSES)


@router.post("", operation_id="createSubject", status_code=status.HTTP_201_CREATED,
             response_model=SubjectCreated,
             responses={413: PROBLEM_RESPONSES[422] | {"description": "Upload too large"},
                        415: PROBLEM_RESPONSES[422] | {"description": "Not a video"}})
def create_subject(
    response: Response,
    video: Annotated[UploadFile, File(description="A 20 s - 3 min talking video with one face and speech")],
    name: Annotated[str, Form(min_length=1, max_length=200)],
    transcript: Annotated[str | None, Form(max_length=20000)] = None,
    preset: Annotated[Preset, Form()] = "fast",
    webhook: Annotated[str | None, Form(max_length=2000)] = None,
    idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None,
    principal: Principal = Depends(require("write")),
    registry=Depends(get_registry), storage=Depends(get_storage), settings=Depends(get_settings),
    celery=Depends(get_celery),
) -> SubjectCreated:
    """Upload an enrollment video; starts an ``enroll`` job (track -> train -> extract style -> register
    style version -> preview). Bad media is refused here with the problem type the job would report."""
    key = idempotency.check_key(idempotency_key)
    webhook = check_webhook_url(webhook, settings) if webhook else None
    with spool(video.file, settings) as up:
        op = "createSubject"
        fp = idempotency.fingerprint(op, [up.sha256, name, transcript, preset, webhook])
        replay = idempotency.lookup(registry, principal.tenant_id, key, op, fp)
        if replay:
            return _replay(registry, principal, replay.resource_id, response)
        try:
            info = check_video(up.path, settings.enroll_min_seconds, settings.enroll_max_seconds)
        except InputMediaError as e:
            raise Problem(e.code, str(e)) from None
        subject_id, job_id, artifact_id = new_id("sub"), new_id("job"), new_id("art")
        ext = extension_for(info.format)
        skey = subject_upload_key(principal.tenant_id, subject_id, artifact_id, ext)
        stored = storage.put_file(skey, up.path)
    job = enroll_job(job_id, principal.tenant_id, subject_id, artifact_id, preset=preset, transcript=transcript,
                     name=name, media=info.to_json(), max_attempts=settings.job_max_attempts, webhook_url=webhook)
    try:
        with idempotency.claim(registry, principal.tenant_id, key, op, fp, "subject", subject_id, 201) as s:
            s.add(Subject(id=subject_id, tenant_id=principal.tenant_id, name=name, preset=preset,
                          transcript=transcript))
            s.flush()
            s.add(stored_artifact(artifact_id, principal.tenant_id, stored, kind="upload-video",
                                  filename=f"{artifact_id}{ext}", content_type=content_type_for(ext),
                                  subject_id=subject_id, meta=info.to_json()))
            s.add(Recording(id=new_id("rec"), tenant_id=principal.tenant_id, subject_id=subject_id,
                            video_artifact_id=artifact_id, duration_s=info.duration_s, media=info.to_json()))
            s.add(job)
    except idempotency.Replayed as e:  # a concurrent request with this key won: keep nothing of ours
        storage.discard(subject_prefix(principal.tenant_id, subject_id))
        return _replay(registry, principal, e.replay.resource_id, response)
    except BaseException:
        storage.discard(subject_prefix(principal.tenant_id, subject_id))
        raise
    enqueue(celery, job, registry)  # broker down: 201, published later
    response.headers["Location"] = f"/v1/subjects/{subject_id}"
    with registry.session() as s:
        return SubjectCreated(subject=SubjectOut.of(s.get(Subject, subject_id)), job=render_job(s, s.get(Job, job_id)))


def _replay(registry, principal: Principal, subject_id: str, response: Response) -> SubjectCreated:
    """The answer to a repeated Idempotency-Key: the subject and its enroll job as they are now."""
    response.headers["Location"] = f"/v1/subjects/{subject_id}"
    with registry.session() as s:
        subject = scoped_get(s, Subject, subject_id, principal, "subject")
        job = s.scalar(select(Job).where(Job.subject_id == subject_id, Job.kind == "enroll").order_by(Job.id))
        return SubjectCreated(subject=SubjectOut.of(subject, _versions(s, subject_id)), job=render_job(s, job))


def _versions(s, subject_id: str) -> list[StyleVersion]:
    return list(s.scalars(select(StyleVersion).where(StyleVersion.subject_id == subject_id)
                          .order_by(StyleVersion.version)))


@router.get("", operation_id="listSubjects", response_model=SubjectList)
def list_subjects(
    principal: Principal = Depends(require("read")), registry=Depends(get_registry),
    status_: Annotated[str | None, Query(alias="status", pattern="^(enrolling|ready|failed)$")] = None,
    cursor: Annotated[str | None, Query(max_length=40)] = None,
    limit: Annotated[int, Query(ge=1, le=200)] = 50,
) -> SubjectList:
    """Subjects of the caller's tenant, newest first."""
    with registry.session() as s:
        q = select(Subject).where(Subject.tenant_id == principal.tenant_id).order_by(Subject.id.desc())
        if status_:
            q = q.where(Subject.status == status_)
        if cursor:
            q = q.where(Subject.id < cursor)
        rows = list(s.scalars(q.limit(limit + 1)))
        more = len(rows) > limit
        rows = rows[:limit]
        return SubjectList(items=[SubjectOut.of(r, _versions(s, r.id)) for r in rows],
                           next_cursor=rows[-1].id if more else None)


@router.get("/{subject_id}", operation_id="getSubject", response_model=SubjectOut)
def get_subject(subject_id: str, principal: Principal = Depends(require("read")),
                registry=Depends(get_registry)) -> SubjectOut:
    """A subject with its status, tracking quality and style versions (with metrics and preview)."""
    with registry.session() as s:
        subject = scoped_get(s, Subject, subject_id, principal, "subject")
        return SubjectOut.of(subject, _versions(s, subject_id))


@router.delete("/{subject_id}", operation_id="deleteSubject", status_code=status.HTTP_204_NO_CONTENT,
               response_class=Response)
def delete_subject(subject_id: str, principal: Principal = Depends(require("write")),
                   registry=Depends(get_registry), storage=Depends(get_storage)) -> Response:
    """Delete a subject, its style versions and all its artifacts (uploads, checkpoints, previews).
    A running enroll job is canceled."""
    with registry.session() as s:
        subject = scoped_get(s, Subject, subject_id, principal, "subject")
        tenant_id = subject.tenant_id
        running = list(s.scalars(select(Job.id).where(Job.subject_id == subject_id,
                                                      Job.status.in_([JobStatus.queued.value,
                                                                      JobStatus.running.value]))))
    for job_id in running:
        request_cancel(registry, job_id)
    with registry.session() as s:
        keys = list(s.scalars(select(Artifact.storage_key).where(Artifact.subject_id == subject_id)))
        for a in s.scalars(select(Artifact).where(Artifact.subject_id == subject_id)):
            s.delete(a)
        s.delete(s.get(Subject, subject_id))
    for key in keys:
        storage.delete_prefix(key)
    storage.delete_prefix(subject_prefix(tenant_id, subject_id))
    return Response(status_code=204)
