"""``POST /v1/animations``: speech (an audio file, or text spoken by espeak-ng) -> an ``animate`` job."""

from __future__ import annotations

import asyncio
import json
import re
import time
from typing import Any, cast

from fastapi import APIRouter, Depends, Request, Response
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from psfa.errors import InputMediaError
from psfa.settings import Settings
from service import idempotency
from service.auth import Principal, require
from service.deps import get_celery, get_registry, get_settings, get_storage
from service.dispatch import enqueue
from service.domain.envelopes import render_job
from service.domain.jobs import animate_job
from service.domain.keys import job_input_key, job_prefix
from service.domain.problems import Problem
from service.domain.records import stored_artifact
from service.media import check_audio
from service.registry.ids import new_id
from service.registry.models import Artifact, Job, StyleVersion, Subject
from service.routes.common import scoped_get
from service.schemas.animations import MODELS_DESCRIPTION, AnimationTextRequest, Closures, Models, OutputFormat
from service.schemas.common import PROBLEM_RESPONSES
from service.schemas.jobs import JobEnvelope
from service.uploads import content_type_for, extension_for, spool
from service.webhooks import check_webhook_url

router = APIRouter(prefix="/v1/animations", tags=["animations"], responses=PROBLEM_RESPONSES)

_FORMATS = set(OutputFormat.__args__)  # type: ignore[attr-defined]
_CLOSURES: tuple[str, ...] = Closures.__args__  # type: ignore[attr-defined]
_MODELS: tuple[str, ...] = Models.__args__  # type: ignore[attr-defined]
TRANSCRIPT_MAX_CHARS = 20000
_PREFER_WAIT = re.compile(r"(?:^|[;,\s])wait=(\d+(?:\.\d+)?)")

_MULTIPART_SCHEMA = {
    "type": "object", "required": ["audio"],
    "properties": {
        "audio": {"type": "string", "format": "binary", "description": "Speech: WAV, FLAC, MP3, OGG, M4A ..."},
        "subject_id": {"type": "string"}, "style_version_id": {"type": "string"},
        "outputs": {"type": "string", "description": "Comma-separated: npz, obj, ply, glb, mp4, arkit",
                    "default": "npz"},
        "webhook": {"type": "string", "format": "uri"},
        "transcript": {"type": "string", "maxLength": TRANSCRIPT_MAX_CHARS,
                       "description": "What is said (English): the lips close on every /p b m/ that forced "
                                      "alignment finds in the audio; the job's output says how many"},
        "closures": {"type": "string", "enum": list(_CLOSURES), "default": "auto",
                     "description": "`auto`: close the lips on the transcript's /p b m/ when one is given; "
                                    "`recognise`: without a transcript, recognise the (English) words first "
                                    "(0.2-0.4 s per second of speech; queued, never on the fast path); `off`"},
        "models": {"type": "string", "enum": list(_MODELS), "default": "all", "description": MODELS_DESCRIPTION},
    },
}


def prefer_wait(header: str | None, settings: Settings) -> float:
    """Seconds from ``Prefer: wait=N`` (capped by settings.prefer_wait_max_s), 0 when absent."""
    if not header:
        return 0.0
    m = _PREFER_WAIT.search(header)
    return min(float(m.group(1)), settings.prefer_wait_max_s) if m else 0.0


def _resolve_style(registry, principal: Principal, subject_id: str | None,
                   style_version_id: str | None) -> StyleVersion:
    with registry.session() as s:
        if style_version_id:
            return scoped_get(s, StyleVersion, style_version_id, principal, "style version")
        subject = scoped_get(s, Subject, subject_id or "", principal, "subject")
        if not subject.current_style_version_id:
            raise Problem("subject-not-ready", f"subject {subject.id} is {subject.status}; it has no style yet")
        return s.get(StyleVersion, subject.current_style_version_id)


def _outputs(raw: Any) -> list[str]:
    items = raw if isinstance(raw, list) else [p for part in (raw or "npz").split(",") if (p := part.strip())]
    bad = [o for o in items if o not in _FORMATS]
    if bad or not items:
        raise Problem("validation-error", f"outputs must be among {sorted(_FORMATS)}; got {bad or items}")
    return list(dict.fromkeys(items))


@router.post("", operation_id="createAnimation", status_code=202, response_model=JobEnvelope,
             responses={200: {"model": JobEnvelope, "description": "Finished within `Prefer: wait`"},
                        413: PROBLEM_RESPONSES[422] | {"description": "Upload too large"},
                        415: PROBLEM_RESPONSES[422] | {"description": "Not audio"},
                        409: PROBLEM_RESPONSES[422] | {"description": "Subject not ready"}},
             openapi_extra={
                 "parameters": [
                     {"name": "Idempotency-Key", "in": "header", "required": False, "schema": {"type": "string"}},
                     {"name": "Prefer", "in": "header", "required": False, "schema": {"type": "string"},
                      "description": "`wait=N`: answer 200 with the finished job if it is done within N s"}],
                 "requestBody": {"required": True, "content": {
                     "multipart/form-data": {"schema": _MULTIPART_SCHEMA},
                     "application/json": {"schema": AnimationTextRequest.model_json_schema(
                         ref_template="#/components/schemas/{model}")}}}})
async def create_animation(request: Request, response: Response, principal: Principal = Depends(require("write")),
                           registry=Depends(get_registry), storage=Depends(get_storage),
                           settings: Settings = Depends(get_settings), celery=Depends(get_celery)) -> Any:
    """Animate speech in a subject's style: multipart with an ``audio`` file, or JSON ``{"text": ...}``
    (spoken by espeak-ng). Outputs: ``npz``, ``obj``, ``ply``, ``glb``, ``mp4``, ``arkit`` (ARKit-52 weights:
    JSON, a Live Link Face CSV and a GLB with ARKit-named morph targets). Returns 202 with the job,
    or 200 with the finished job when ``Prefer: wait=N`` and it finishes in time."""
    key = idempotency.check_key(request.headers.get("Idempotency-Key"))
    ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
    op = "createAnimation"
    if ctype == "application/json":
        try:  # size and nesting are bounded before this (service.app.BodyLimits)
            body = await request.json()
        except (json.JSONDecodeError, UnicodeDecodeError):
            raise Problem("malformed-json", "the request body is not valid JSON") from None
        except RecursionError:  # only if the app runs without BodyLimits
            raise Problem("json-too-deep", "the JSON body is nested too deeply") from None
        try:
            req = AnimationTextRequest.model_validate(body)
        except ValidationError as e:
            raise Problem("validation-error", "; ".join(f"{'.'.join(map(str, x['loc']))}: {x['msg']}"
                                                         for x in e.errors())[:2000]) from None
        webhook = check_webhook_url(str(req.webhook), settings) if req.webhook else None
        fp = idempotency.fingerprint(op, body)
        replay = await run_in_threadpool(idempotency.lookup, registry, principal.tenant_id, key, op, fp)
        if replay:
            return await _replayed(registry, principal, replay, response)
        style = await run_in_threadpool(_resolve_style, registry, principal, req.subject_id, req.style_version_id)
        job = animate_job(new_id("job"), principal.tenant_id, style,
                          {"source": "text", "text": req.text, "voice": req.voice, "closures": req.closures,
                           **({"models": req.models} if req.models != "all" else {})},
                          list(dict.fromkeys(req.outputs)),
                          max_attempts=settings.job_max_attempts, webhook_url=webhook)
        try:
            await run_in_threadpool(_store_job, registry, job, None, principal, key, op, fp)
        except idempotency.Replayed as e:  # a concurrent request with this key won
            return await _replayed(registry, principal, e.replay, response)
    elif ctype in ("multipart/form-data", "application/x-www-form-urlencoded"):
        try:
            form = await request.form(max_files=1, max_fields=20)
        except Exception as e:  # noqa: BLE001 - starlette raises MultiPartException / HTTPException for bad bodies
            raise Problem("bad-request", f"the multipart body cannot be parsed: {e}") from None
        audio = form.get("audio")
        if not isinstance(audio, UploadFile):
            raise Problem("missing-file", "send the speech as a multipart file field named 'audio'")
        fields = {k: form.get(k) for k in ("subject_id", "style_version_id", "outputs", "webhook", "transcript",
                                           "closures", "models")}
        if any(v is not None and not isinstance(v, str) for v in fields.values()):
            raise Problem("validation-error", "subject_id, style_version_id, outputs, webhook, transcript, closures "
                                              "and models are text fields")
        fields["closures"] = fields["closures"] or "auto"
        if fields["closures"] not in _CLOSURES:
            raise Problem("validation-error", f"closures must be one of {', '.join(_CLOSURES)}; got {fields['closures']!r}")
        fields["models"] = fields["models"] or "all"
        if fields["models"] not in _MODELS:
            raise Problem("validation-error", f"models must be one of {', '.join(_MODELS)}; got {fields['models']!r}")
        if fields["transcript"] is not None and len(cast(str, fields["transcript"])) > TRANSCRIPT_MAX_CHARS:
            raise Problem("validation-error", f"transcript is longer than {TRANSCRIPT_MAX_CHARS} characters")
        fields["transcript"] = (cast(str, fields["transcript"]) or "").strip() or None
        if not fields["subject_id"] and not fields["style_version_id"]:
            raise Problem("validation-error", "give subject_id or style_version_id")
        outputs = _outputs(fields["outputs"])
        webhook = check_webhook_url(cast(str, fields["webhook"]), settings) if fields["webhook"] else None
        job = await run_in_threadpool(_create_from_upload, audio, fields, outputs, webhook, principal, registry,
                                      storage, settings, key, op)
        if isinstance(job, JobEnvelope):  # a replay
            response.headers["Location"] = f"/v1/jobs/{job.id}"
            return job
    else:
        raise Problem("unsupported-media-type", "send multipart/form-data (an audio file) or application/json (text)")
    # a short animation runs in this process when a slot is free (service/fast_animate.py), else queued
    fast = getattr(request.app.state, "fast_animate", None)
    running_here = await run_in_threadpool(fast.submit, job) if fast is not None else None
    if running_here is None:
        await run_in_threadpool(enqueue, celery, job, registry)  # broker down: 202, published later
    wait = prefer_wait(request.headers.get("Prefer"), settings)
    deadline = time.monotonic() + wait
    if running_here is not None and wait:
        try:  # shielded: a timeout or a client gone leaves the job running
            await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(running_here)), wait)
        except TimeoutError:
            pass
    envelope = await _replay_job(registry, principal, job.id)
    while wait and envelope.status in ("queued", "running") and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
        envelope = await _replay_job(registry, principal, job.id)
    response.headers["Location"] = f"/v1/jobs/{job.id}"
    if wait:
        response.headers["Preference-Applied"] = f"wait={wait:g}"
    if envelope.status not in ("queued", "running"):
        response.status_code = 200
    return envelope


def _create_from_upload(audio: UploadFile, fields: dict, outputs: list[str], webhook: str | None,
                        principal: Principal, registry, storage, settings: Settings, key: str | None, op: str):
    with spool(audio.file, settings) as up:
        fp = idempotency.fingerprint(op, [up.sha256, fields["subject_id"], fields["style_version_id"], outputs,
                                          webhook, *([fields["transcript"]] if fields["transcript"] else []),
                                          *([fields["closures"]] if fields["closures"] != "auto" else []),
                                          *([f"models={fields['models']}"] if fields["models"] != "all" else [])])
        replay = idempotency.lookup(registry, principal.tenant_id, key, op, fp)
        if replay:
            with registry.session() as s:
                return render_job(s, scoped_get(s, Job, replay.resource_id, principal, "job"))
        style = _resolve_style(registry, principal, fields["subject_id"], fields["style_version_id"])
        try:
            info = check_audio(up.path, settings.animate_max_seconds)
        except InputMediaError as e:
            raise Problem(e.code, str(e)) from None
        job_id, artifact_id = new_id("job"), new_id("art")
        ext = extension_for(info.format)
        skey = job_input_key(principal.tenant_id, job_id, artifact_id, ext)
        stored = storage.put_file(skey, up.path)
    artifact = stored_artifact(artifact_id, principal.tenant_id, stored, kind="upload-audio",
                               filename=f"{artifact_id}{ext}", content_type=content_type_for(ext), job_id=job_id,
                               meta=info.to_json())
    speech = {"source": "audio", "audio_artifact_id": artifact_id}
    if fields["transcript"]:
        speech["transcript"] = fields["transcript"]
    if fields["closures"] != "auto":
        speech["closures"] = fields["closures"]
    if fields["models"] != "all":
        speech["models"] = fields["models"]
    job = animate_job(job_id, principal.tenant_id, style, speech, outputs, max_attempts=settings.job_max_attempts, webhook_url=webhook,
                      measured={"duration_s": round(info.duration_s, 3)})
    try:
        _store_job(registry, job, artifact, principal, key, op, fp)
    except idempotency.Replayed as e:  # a concurrent request with this key won: keep nothing of ours
        storage.discard(job_prefix(principal.tenant_id, job_id))
        with registry.session() as s:
            return render_job(s, scoped_get(s, Job, e.replay.resource_id, principal, "job"))
    except BaseException:
        storage.discard(job_prefix(principal.tenant_id, job_id))
        raise
    return job


def _store_job(registry, job: Job, artifact: Artifact | None, principal: Principal, key, op, fp) -> None:
    """Job, its input artifact and the idempotency record in one transaction; raises
    :class:`idempotency.Replayed` when a concurrent request with the key committed first."""
    with idempotency.claim(registry, principal.tenant_id, key, op, fp, "job", job.id, 202) as s:
        s.add(job)
        if artifact is not None:
            s.add(artifact)


async def _replayed(registry, principal: Principal, replay: idempotency.Replay, response: Response) -> JobEnvelope:
    """The answer to a repeated Idempotency-Key: the job as it is now, with its Location."""
    response.headers["Location"] = f"/v1/jobs/{replay.resource_id}"
    return await _replay_job(registry, principal, replay.resource_id)


async def _replay_job(registry, principal: Principal, job_id: str) -> JobEnvelope:
    def _get() -> JobEnvelope:
        with registry.session() as s:
            return render_job(s, scoped_get(s, Job, job_id, principal, "job"))

    return await run_in_threadpool(_get)
