"""Thin Celery tasks: take a job id, call psfa, write progress and results to the registry.

Each task is idempotent: a duplicate delivery of a finished, canceled or live-elsewhere job is a no-op
(the claim refuses it), a rerun after a crash starts the attempt from a clean work folder and
registers outputs only together with the job's success.
"""

from __future__ import annotations

import logging
import os

from celery import Celery
from celery.exceptions import SoftTimeLimitExceeded

from psfa.errors import UserError
from service.domain.problems import problem_body, problem_from_user_error
from service.domain.routing import WEBHOOK_ROUTE, task_for_kind
from service.registry import jobs as jobstate
from service.registry.models import Job
from service.storage import StorageUnavailable
from worker.context import get_context
from worker.runtime import JobCanceled, JobRun

log = logging.getLogger(__name__)


def _worker_name(task) -> str:
    return f"{task.request.hostname or 'worker'}:{os.getpid()}"


def run_job(app: Celery, task, job_id: str, body) -> str:
    """Claim ``job_id`` and run ``body(run)``; map every outcome onto the job's state."""
    ctx = get_context(app)
    run = JobRun(ctx, job_id, _worker_name(task))
    try:
        run.claim()
    except jobstate.ClaimRefused as e:
        log.info("skipping: %s", e)
        _after_terminal(app, ctx, job_id)
        return "skipped"
    return run_claimed(app, ctx, run, body)


def run_claimed(app: Celery, ctx, run: JobRun, body) -> str:
    """Run ``body(run)`` for a claimed job and map every outcome onto its state, then its webhook. Also
    the API's fast path for short animations (service/fast_animate.py), with the API's Celery app."""
    job_id = run.job_id
    outcome = "failed"
    try:
        body(run)
        outcome = "succeeded"
    except JobCanceled:
        run.log("canceled at a stage boundary or progress check", "warning")
        run.canceled()
        outcome = "canceled"
    except SoftTimeLimitExceeded:
        run.fail(problem_body("timeout", f"the job ran past {ctx.settings.task_soft_time_limit_s} s"))
    except UserError as e:
        run.log(f"{e.code}: {e}", "error")
        run.fail(problem_from_user_error(e))
    except StorageUnavailable as e:  # an outage, not a bug: the same problem type the API answers
        run.log(f"storage-unavailable: {e}", "error")
        run.fail(problem_body("storage-unavailable", f"{e}; retry the job when the store is writable again"))
    except Exception as e:  # any other failure ends the job with a clear error
        log.exception("job %s failed", job_id)
        run.log(f"internal error: {type(e).__name__}: {e}", "error")
        run.fail(problem_body("internal-error", f"{type(e).__name__}: {str(e)[:500]}"))
    finally:
        run.close()
        run.cleanup()
    _on_finished(ctx, job_id, outcome)
    _after_terminal(app, ctx, job_id)
    return outcome


def _on_finished(ctx, job_id: str, outcome: str) -> None:
    from worker.enroll import on_enroll_finished

    with ctx.registry.session() as s:
        job = s.get(Job, job_id)
        kind = job.kind if job else None
    if kind == "enroll":
        on_enroll_finished(ctx, job_id)


def _after_terminal(app: Celery, ctx, job_id: str) -> None:
    """Queue the webhook delivery of a finished job (once)."""
    from worker.webhook import schedule_delivery

    delivery_id = schedule_delivery(ctx, job_id)
    if delivery_id:
        app.send_task(WEBHOOK_ROUTE.task, args=[delivery_id], queue=WEBHOOK_ROUTE.queue)


def register_tasks(app: Celery) -> None:
    """Define the tasks on ``app`` (names are the API's contract, see service/domain/routing.py)."""
    settings = app.psfa_settings

    @app.task(name=task_for_kind("enroll"), bind=True, acks_late=True, reject_on_worker_lost=True, max_retries=0)
    def enroll(self, job_id: str) -> str:
        from worker.enroll import run_enroll

        return run_job(app, self, job_id, run_enroll)

    @app.task(name=task_for_kind("animate"), bind=True, acks_late=True, reject_on_worker_lost=True, max_retries=0)
    def animate(self, job_id: str) -> str:
        from worker.animate import run_animate

        return run_job(app, self, job_id, run_animate)

    @app.task(name=WEBHOOK_ROUTE.task, bind=True, acks_late=True, max_retries=settings.webhook_max_attempts)
    def deliver_webhook(self, delivery_id: str) -> str:
        from worker.webhook import deliver

        result = deliver(get_context(app), delivery_id)
        if result.retry:
            raise self.retry(countdown=result.retry_in_s)
        return result.status

    app.psfa_tasks = {"enroll": enroll, "animate": animate, "deliver_webhook": deliver_webhook}
