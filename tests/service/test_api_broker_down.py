"""The broker unreachable (Redis restarting): the API keeps answering. A new job is accepted (202 / 201:
it is in the registry), ``queued`` with stage ``unpublished``, and the worker janitor publishes it once
the broker answers (before: the publish error escaped as a 500 and the job waited for
``queued_resend_s``, 15 min, to be sent)."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import select
from svc_api import make_api
from svc_procs import free_port

from service.registry import jobs as jobstate
from service.registry.models import Job, JobLog, StyleVersion, Subject
from worker.heartbeat import requeue_lost


class _Recorder:
    """A Celery stand-in for the janitor's publishes (records them)."""

    def __init__(self) -> None:
        self.sent: list[str] = []

    def send_task(self, name, args, queue):
        self.sent.append(args[0])


@pytest.fixture()
def down(settings_env: Path):
    a = make_api(settings_env, broker_url=f"redis://127.0.0.1:{free_port()}/0",  # nothing listens there
                 enroll_min_seconds=1.0, enroll_max_seconds=8.0)
    with a.app.state.registry.session() as s:
        s.add(Subject(id="sub_ok", tenant_id="ten_a", name="r", status="ready", current_style_version_id="sty_ok"))
        s.flush()
        s.add(StyleVersion(id="sty_ok", tenant_id="ten_a", subject_id="sub_ok", version=1, code=[0.0] * 8,
                           checkpoint_key="nowhere"))
    yield a
    a.client.close()
    a.app.state.registry.dispose()


def test_a_job_posted_while_the_broker_is_down_is_accepted_and_published_later(down) -> None:
    r = down.client.post("/v1/animations", headers=down.h(), json={"text": "hello", "subject_id": "sub_ok"})
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["status"] == "queued" and body["progress"]["stage"] == "unpublished"
    assert down.client.get(f"/v1/jobs/{body['id']}", headers=down.h()).status_code == 200
    health = down.client.get("/v1/health")
    assert health.status_code == 200 and health.json()["checks"]["broker"]["ok"] is False
    ready = down.client.get("/v1/health/ready")
    assert ready.status_code == 503 and "broker" in ready.json()["failed"]

    registry = down.app.state.registry
    with registry.session() as s:
        assert "broker could not be reached" in s.scalar(select(JobLog.message).where(JobLog.job_id == body["id"]))
    celery = _Recorder()  # the broker is back: the next heartbeat publishes it, once
    assert requeue_lost(registry, celery, resend_queued_after_s=900) == [body["id"]] and celery.sent == [body["id"]]
    with registry.session() as s:
        assert s.get(Job, body["id"]).progress_stage == "queued"
    assert requeue_lost(registry, celery, resend_queued_after_s=900) == []
    assert jobstate.resend_stale_queued(registry, None) == []


class _TornConnection(_Recorder):
    """Its first publish fails as kombu's redis transport does on a connection that a broker restart
    tore down (seen in the Redis-restart chaos test: the heartbeat's resend raised it and the job, its
    ``unpublished`` mark already cleared, waited for ``queued_resend_s``)."""

    def __init__(self) -> None:
        super().__init__()
        self.failures = 1

    def send_task(self, name, args, queue):
        if self.failures:
            self.failures -= 1
            raise AttributeError("'NoneType' object has no attribute 'client'")
        super().send_task(name, args, queue)


def test_a_resend_that_fails_on_a_torn_connection_is_tried_again_next_beat(down) -> None:
    r = down.client.post("/v1/animations", headers=down.h(), json={"text": "hello", "subject_id": "sub_ok"})
    job_id = r.json()["id"]
    registry = down.app.state.registry
    celery = _TornConnection()
    requeue_lost(registry, celery, resend_queued_after_s=900)  # the broker is back, the publish fails
    with registry.session() as s:
        assert s.get(Job, job_id).progress_stage == "unpublished" and celery.sent == []
    assert requeue_lost(registry, celery, resend_queued_after_s=900) == [job_id] and celery.sent == [job_id]
    with registry.session() as s:
        assert s.get(Job, job_id).progress_stage == "queued"


def test_a_subject_posted_while_the_broker_is_down_is_201(down, media) -> None:
    with open(media["ok_video"], "rb") as f:
        r = down.client.post("/v1/subjects", headers=down.h(), data={"name": "ann", "preset": "tiny"},
                             files={"video": ("v.mp4", f, "video/mp4")})
    assert r.status_code == 201, r.text
    assert r.json()["job"]["progress"]["stage"] == "unpublished"
