"""The jobs the API builds (service/domain/jobs.py): the animate job of both request shapes and the enroll
job, with their queues and the input in a fixed order (the job envelope shows it as stored)."""

from __future__ import annotations

from service.domain.jobs import animate_job, enroll_job
from service.registry.models import StyleVersion

STYLE = StyleVersion(id="sty_1", tenant_id="ten_1", subject_id="sub_1", version=1, code=[0.0])


def test_a_text_animation() -> None:
    job = animate_job("job_1", "ten_1", STYLE, {"source": "text", "text": "hi", "voice": "en-us"}, ["npz", "mp4"],
                      max_attempts=3, webhook_url=None)
    assert (job.id, job.tenant_id, job.kind, job.queue, job.subject_id, job.style_version_id, job.max_attempts,
            job.webhook_url) == ("job_1", "ten_1", "animate", "cpu", "sub_1", "sty_1", 3, None)
    assert list(job.input.items()) == [("source", "text"), ("text", "hi"), ("voice", "en-us"), ("subject_id", "sub_1"),
                                       ("style_version_id", "sty_1"), ("outputs", ["npz", "mp4"])]


def test_an_audio_animation() -> None:
    job = animate_job("job_2", "ten_1", STYLE, {"source": "audio", "audio_artifact_id": "art_1"}, ["npz"],
                      max_attempts=2, webhook_url="https://example.com/hook", measured={"duration_s": 1.25})
    assert (job.queue, job.max_attempts, job.webhook_url) == ("cpu", 2, "https://example.com/hook")
    assert list(job.input.items()) == [("source", "audio"), ("audio_artifact_id", "art_1"), ("subject_id", "sub_1"),
                                       ("style_version_id", "sty_1"), ("outputs", ["npz"]), ("duration_s", 1.25)]


def test_an_enrollment() -> None:
    job = enroll_job("job_3", "ten_1", "sub_9", "art_2", preset="tiny", transcript=None, name="Ann",
                     media={"duration_s": 30.0}, max_attempts=3, webhook_url=None)
    assert (job.id, job.tenant_id, job.kind, job.queue, job.subject_id, job.style_version_id, job.max_attempts,
            job.webhook_url) == ("job_3", "ten_1", "enroll", "train", "sub_9", None, 3, None)
    assert list(job.input.items()) == [("subject_id", "sub_9"), ("video_artifact_id", "art_2"), ("preset", "tiny"),
                                       ("transcript", None), ("name", "Ann"), ("media", {"duration_s": 30.0})]
