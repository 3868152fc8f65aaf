"""The enroll job: validate the upload -> track -> train -> extract style -> register the style version
-> render a preview MP4 of the new style speaking a fixed reference sentence."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from sqlalchemy import select

from service.domain.keys import preview_key, recording_prefix, style_checkpoint_prefix
from service.domain.problems import problem_body
from service.domain.records import register_style_version, stored_artifact
from service.media import check_video
from service.registry.ids import new_id
from service.registry.models import Artifact, Job, Recording, StyleVersion, Subject, SubjectStatus
from worker.context import WorkerContext
from worker.runtime import JobCanceled, JobRun

log = logging.getLogger(__name__)

# percent windows of the stages (psfa reports track / prepare / train / style inside PIPELINE)
VALIDATE = (0.0, 3.0)
PIPELINE = (3.0, 85.0)
REGISTER = (85.0, 88.0)
PREVIEW = (88.0, 100.0)


def style_version_id(job_id: str) -> str:
    """Deterministic per job, so a rerun of the same job registers the same version (idempotent)."""
    return "sty_" + job_id.split("_", 1)[1]


def run_enroll(run: JobRun) -> None:
    from psfa import pipeline

    ctx, job = run.ctx, run.job
    assert job is not None and job.subject_id is not None  # an enroll job belongs to its subject
    inp = job.input
    with ctx.registry.session() as s:
        video = s.get(Artifact, inp["video_artifact_id"])
        if video is None or s.get(Subject, inp["subject_id"]) is None:
            raise JobCanceled(job.id)  # the subject was deleted meanwhile
    work = run.work_dir()
    with run.stage("validate", *VALIDATE):
        local = work / ("input" + (video.filename[video.filename.rfind("."):] if "." in video.filename else ""))
        ctx.storage.download_to(video.storage_key, local)
        check_video(local, ctx.settings.enroll_min_seconds, ctx.settings.enroll_max_seconds)
    with run.stage("track", *PIPELINE):
        recording = _tracked_recording(run, local, work)
        result = pipeline.enroll(recording, work / "enroll", preset=inp.get("preset", "fast"),
                                 transcript=inp.get("transcript") or None, progress=run.progress,
                                 base_model=ctx.settings.base_model_dir, aux_corpora=tuple(ctx.settings.aux_corpora),
                                 threads=ctx.settings.fine_tune_threads())
    if result.metrics.get("budget_met") is False:
        run.log(f"fine-tuning got {result.metrics.get('steps')} of {result.metrics.get('steps_planned')} planned "
                "steps before its time cap: the style version records this (metrics.budget_met false) and is "
                "less fitted than planned; re-enroll on a less busy worker for the full budget", "warning")
    sv_id = style_version_id(job.id)
    with run.stage("register", *REGISTER):
        ck_key = style_checkpoint_prefix(job.tenant_id, job.subject_id, sv_id)
        ctx.storage.delete_prefix(ck_key)  # a crashed earlier attempt may have left a partial upload
        ctx.storage.put_dir(ck_key, result.checkpoint_dir)
        version = _register(ctx, job, sv_id, ck_key, result)
        run.log(f"registered style version {version} ({sv_id}), code of {len(result.style_code)} values")
        companion = result.metrics.get("companion")
        if companion:  # psfa.inference.companion
            run.log(f"two models: the base and the companion base ({companion.get('featurizer')}, "
                    f"{companion.get('steps')} of the steps); animations average them, streams use the first")
    preview_id, preview_error = None, None
    with run.stage("preview", *PREVIEW):
        try:
            preview_id = _preview(run, sv_id, result)
        except JobCanceled:
            raise
        except Exception as e:  # noqa: BLE001 - a preview failure must not lose a trained style
            preview_error = f"{type(e).__name__}: {e}"
            run.log(f"preview not rendered: {preview_error}", "warning")
    with ctx.registry.session() as s:
        subject = s.get(Subject, job.subject_id)
        if subject is None:
            raise JobCanceled(job.id)
        subject.status = SubjectStatus.ready.value
        subject.quality = dict(result.quality)
        subject.error = None
        subject.current_style_version_id = sv_id
    output: dict[str, Any] = {"subject_id": job.subject_id, "style_version_id": sv_id, "version": version,
              "metrics": result.metrics, "quality": result.quality, "preview_artifact_id": preview_id,
              "preview_url": f"/v1/artifacts/{preview_id}" if preview_id else None, "artifacts": []}
    if preview_error:
        output["preview_error"] = preview_error
    run.succeed(output)


#: share of the pipeline's window that tracking takes (psfa.pipeline reports track as 0-0.3)
TRACK_SHARE = 0.3
COMPLETE_MARKER = "complete.json"


def _tracked_recording(run: JobRun, video: Path, work: Path) -> Path:
    """Track the video, or reuse the tracking of an earlier attempt of this job (kept in the artifact
    store with a completion marker written last), so a crash during training does not re-track."""
    import json

    ctx, job = run.ctx, run.job
    assert job is not None and job.subject_id is not None  # an enroll job belongs to its subject
    key = recording_prefix(job.tenant_id, job.subject_id, job.id)
    folder = work / "recording"
    if ctx.storage.exists(f"{key}/{COMPLETE_MARKER}"):
        local = ctx.storage.fetch_dir(key, folder)  # a local store answers its own folder
        run.log("reusing the tracking of an earlier attempt")
        run.progress("track", TRACK_SHARE)
        return local
    from psfa.tracking import track  # imports MediaPipe: only when tracking is needed

    ctx.storage.delete_prefix(key)
    track(video, out_dir=folder, progress=lambda stage, f: run.progress("track", TRACK_SHARE * f))
    ctx.storage.put_dir(key, folder)
    (work / COMPLETE_MARKER).write_text(json.dumps({"job_id": job.id}))
    ctx.storage.put_file(f"{key}/{COMPLETE_MARKER}", work / COMPLETE_MARKER)
    return folder


def _register(ctx: WorkerContext, job: Job, sv_id: str, ck_key: str, result) -> int:
    assert job.subject_id is not None  # an enroll job belongs to its subject
    with ctx.registry.session() as s:
        version = register_style_version(s, sv_id, tenant_id=job.tenant_id, subject_id=job.subject_id,
                                         job_id=job.id, code=result.style_code, checkpoint_key=ck_key,
                                         metrics=result.metrics, preset=job.input.get("preset", "fast"))
        rec = s.scalar(select(Recording).where(Recording.subject_id == job.subject_id).order_by(Recording.id))
        if rec is not None:
            rec.quality = dict(result.quality)
        return version


def _preview(run: JobRun, sv_id: str, result) -> str:
    """Render the new style saying the reference sentence; store it as the subject's artifact."""
    from psfa import pipeline
    from psfa.render import render_mp4
    from worker.tts import REFERENCE_SENTENCE, synthesize

    ctx, job = run.ctx, run.job
    assert job is not None and job.subject_id is not None  # an enroll job belongs to its subject
    audio = synthesize(REFERENCE_SENTENCE)
    anim = pipeline.animate(audio, result.checkpoint_dir, result.style_code)
    run.progress("preview", 0.3)
    path = run.work_dir_path() / "preview.mp4"
    render_mp4(anim, path, mode="shaded", size=384,
               progress=lambda _s, f: run.progress("preview", 0.3 + 0.6 * f))
    art_id = new_id("art")
    key = preview_key(job.tenant_id, job.subject_id, art_id)
    stored = ctx.storage.put_file(key, path)
    with ctx.registry.session() as s:
        s.add(stored_artifact(art_id, job.tenant_id, stored, kind="preview-mp4", filename=f"preview-{sv_id}.mp4",
                              content_type="video/mp4", subject_id=job.subject_id, job_id=job.id,
                              meta={"style_version_id": sv_id, "sentence": REFERENCE_SENTENCE,
                                    "frames": anim.num_frames}))
        sv = s.get(StyleVersion, sv_id)
        if sv is not None:
            sv.preview_artifact_id = art_id
    return art_id


def on_enroll_finished(ctx: WorkerContext, job_id: str) -> None:
    """A failed or canceled enrollment marks its subject failed (unless an earlier style exists)."""
    with ctx.registry.session() as s:
        job = s.get(Job, job_id)
        if job is None or job.status not in ("failed", "canceled") or not job.subject_id:
            return
        subject = s.get(Subject, job.subject_id)
        if subject is None:
            return
        if subject.current_style_version_id is None:
            subject.status = SubjectStatus.failed.value
        subject.error = job.error or problem_body("internal-error", "enrollment did not finish")
