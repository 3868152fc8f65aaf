"""Sending jobs to the workers. Task names and queues are fixed here and in worker/celery_app.py."""

from __future__ import annotations

import logging

from celery import Celery

from service.registry.models import Job

log = logging.getLogger(__name__)

TASK_FOR_KIND = {"enroll": "psfa.enroll", "animate": "psfa.animate"}
QUEUE_FOR_KIND = {"enroll": "train", "animate": "cpu"}


def enqueue(celery: Celery, job: Job) -> None:
    """Publish the job's task (the task takes only the job id)."""
    celery.send_task(TASK_FOR_KIND[job.kind], args=[job.id], queue=job.queue)
    log.info("enqueued %s job %s on %s", job.kind, job.id, job.queue)
