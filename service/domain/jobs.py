"""Building jobs: the rows the API commits to the registry before it publishes them to the workers."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from service.domain.routing import queue_for_kind
from service.registry.models import Job, StyleVersion


def animate_job(job_id: str, tenant_id: str, style: StyleVersion, speech: Mapping[str, Any], outputs: list[str],
                *, max_attempts: int, webhook_url: str | None, measured: Mapping[str, Any] | None = None) -> Job:
    """An ``animate`` job that speaks in ``style`` (not added to a session yet), on the animate queue.

    Its input, in this order: ``speech`` (where the speech comes from: ``{"source": "text", "text": ...,
    "voice": ...}`` or ``{"source": "audio", "audio_artifact_id": ...}``), the style's ``subject_id`` and
    ``style_version_id``, ``outputs``, then ``measured`` (what was measured of an uploaded audio:
    ``{"duration_s": ...}``). The order is kept: the job envelope shows the input as stored."""
    return Job(id=job_id, tenant_id=tenant_id, kind="animate", queue=queue_for_kind("animate"),
               subject_id=style.subject_id, style_version_id=style.id, max_attempts=max_attempts,
               webhook_url=webhook_url,
               input={**speech, "subject_id": style.subject_id, "style_version_id": style.id, "outputs": outputs,
                      **(measured or {})})


def enroll_job(job_id: str, tenant_id: str, subject_id: str, video_artifact_id: str, *, preset: str,
               transcript: str | None, name: str, media: Mapping[str, Any], max_attempts: int,
               webhook_url: str | None) -> Job:
    """An ``enroll`` job for a new subject's uploaded video (not added to a session yet), on the enroll
    queue. Its input: ``subject_id``, ``video_artifact_id``, ``preset``, ``transcript``, ``name`` and
    ``media`` (what was measured of the upload), in this order."""
    return Job(id=job_id, tenant_id=tenant_id, kind="enroll", subject_id=subject_id, queue=queue_for_kind("enroll"),
               max_attempts=max_attempts, webhook_url=webhook_url,
               input={"subject_id": subject_id, "video_artifact_id": video_artifact_id, "preset": preset,
                      "transcript": transcript, "name": name, "media": dict(media)})
