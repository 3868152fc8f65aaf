"""The job state machine and one attempt's runtime, on a real SQLite registry (no broker needed)."""

from __future__ import annotations

import time

import pytest

from psfa.settings import Settings
from service.registry import jobs as jobstate
from service.registry.db import Registry
from service.registry.models import Job, Tenant
from service.storage.local import LocalStorage
from worker.context import WorkerContext
from worker.runtime import JobCanceled, JobRun


@pytest.fixture()
def ctx(tmp_path) -> WorkerContext:
    settings = Settings(data_dir=tmp_path, job_lease_s=0.6)
    reg = Registry(settings.resolved_database_url)
    reg.upgrade()
    with reg.session() as s:
        s.add(Tenant(id="t", name="t"))
    yield WorkerContext(settings, reg, LocalStorage(tmp_path / "artifacts"))
    reg.dispose()


def _job(ctx, job_id="job_1", max_attempts=2) -> str:
    with ctx.registry.session() as s:
        s.add(Job(id=job_id, tenant_id="t", kind="animate", max_attempts=max_attempts, input={}))
    return job_id


def _get(ctx, job_id) -> Job:
    with ctx.registry.session() as s:
        return s.get(Job, job_id)


def test_claim_is_exclusive_while_the_lease_lives(ctx) -> None:
    jid = _job(ctx)
    c = jobstate.claim(ctx.registry, jid, "w1", 30)
    assert c.attempt == 1 and _get(ctx, jid).status == "running"
    with pytest.raises(jobstate.ClaimRefused, match="running on w1"):
        jobstate.claim(ctx.registry, jid, "w2", 30)
    assert jobstate.finish(ctx.registry, jid, "w1", jobstate.JobStatus.succeeded, output={"ok": 1})
    with pytest.raises(jobstate.ClaimRefused, match="already succeeded"):
        jobstate.claim(ctx.registry, jid, "w2", 30)  # a duplicate delivery is a no-op


def test_lost_worker_requeue_and_attempt_cap(ctx) -> None:
    jid = _job(ctx, max_attempts=2)
    jobstate.claim(ctx.registry, jid, "w1", 0.05)
    time.sleep(0.1)
    lost = jobstate.find_lost(ctx.registry)
    assert [j.id for j in lost] == [jid]
    assert jobstate.mark_requeued(ctx.registry, lost[0])
    assert not jobstate.mark_requeued(ctx.registry, lost[0])  # exactly one janitor wins
    assert jobstate.claim(ctx.registry, jid, "w2", 0.05).attempt == 2
    # the old worker cannot finish a job it lost
    assert not jobstate.finish(ctx.registry, jid, "w1", jobstate.JobStatus.succeeded)
    time.sleep(0.1)
    jobstate.mark_requeued(ctx.registry, jobstate.find_lost(ctx.registry)[0])
    with pytest.raises(jobstate.ClaimRefused, match="attempt cap"):
        jobstate.claim(ctx.registry, jid, "w3", 30)
    job = _get(ctx, jid)
    assert job.status == "failed" and job.error["code"] == "worker-lost"


def test_stale_queued_jobs_are_resent_once_per_period(ctx) -> None:
    jid = _job(ctx)
    assert jobstate.resend_stale_queued(ctx.registry, 60) == []
    time.sleep(0.05)
    assert [j.id for j in jobstate.resend_stale_queued(ctx.registry, 0.01)] == [jid]
    assert jobstate.resend_stale_queued(ctx.registry, 0.5) == []  # touched: not again this period
    jobstate.claim(ctx.registry, jid, "w1", 30)
    time.sleep(0.05)
    assert jobstate.resend_stale_queued(ctx.registry, 0.01) == []  # running jobs are not resent


def test_progress_maps_into_stage_windows_and_cancel_stops(ctx) -> None:
    jid = _job(ctx)
    run = JobRun(ctx, jid, "w1", min_interval_s=0.0)
    run.claim()
    try:
        with run.stage("train", 20.0, 60.0):
            run.progress("train", 0.5)
            assert _get(ctx, jid).progress_percent == pytest.approx(40.0)
            run.progress("train", 0.25)  # never goes backwards
            assert _get(ctx, jid).progress_percent == pytest.approx(40.0)
        jobstate.request_cancel(ctx.registry, jid)
        assert _get(ctx, jid).status == "running"  # a running job is only flagged
        with pytest.raises(JobCanceled):
            run.progress("train", 0.9)
        assert run.canceled()
        assert _get(ctx, jid).status == "canceled"
    finally:
        run.close()


def test_succeed_registers_artifacts_atomically(ctx) -> None:
    from service.registry.models import Artifact

    jid = _job(ctx)
    run = JobRun(ctx, jid, "w1")
    run.claim()
    run.close()
    art = Artifact(id="art_1", tenant_id="t", job_id=jid, kind="npz", filename="a.npz", content_type="x", size=1,
                   sha256="0" * 64, storage_key="k")
    with ctx.registry.session() as s:
        s.get(Job, jid).worker = "someone-else"  # the job was taken over: nothing may be registered
    assert not run.succeed({"artifacts": []}, [art])
    with ctx.registry.session() as s:
        assert s.get(Artifact, "art_1") is None
