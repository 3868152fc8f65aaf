"""Which Celery task runs each kind of work, and on which queue: the one table the API (job rows carry
their queue), dispatch (publishing) and the Celery app (its routes and queues) read.

The task names are the contract between the API and the workers; the queues are what a worker listens
on (``python -m worker --queues cpu,train``): ``train`` for enrollments (tracking, training, preview),
``cpu`` for animations and webhook deliveries.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Final


@dataclass(frozen=True)
class Route:
    """A Celery task name and the queue its messages go to."""

    task: str
    queue: str


#: job kind -> its task and queue
JOB_ROUTES: Final = MappingProxyType({
    "enroll": Route("psfa.enroll", "train"),
    "animate": Route("psfa.animate", "cpu"),
})
#: the delivery of a finished job's webhook (not a job of its own)
WEBHOOK_ROUTE: Final = Route("psfa.deliver_webhook", "cpu")
#: the queue a message without a route goes to
DEFAULT_QUEUE: Final = "cpu"
#: every queue, in the order a worker listens on them by default
QUEUES: Final = ("cpu", "train")


def route_for_kind(kind: str) -> Route:
    """The task and queue of a job kind (``KeyError`` for an unknown one)."""
    return JOB_ROUTES[kind]


def queue_for_kind(kind: str) -> str:
    """The queue a job of ``kind`` is published to (and stored with, ``Job.queue``)."""
    return JOB_ROUTES[kind].queue


def task_for_kind(kind: str) -> str:
    """The Celery task name that runs a job of ``kind``."""
    return JOB_ROUTES[kind].task


def celery_task_routes() -> dict[str, dict[str, str]]:
    """Celery's ``task_routes``: every task name -> ``{"queue": ...}``, job tasks then the webhook."""
    routes = [*JOB_ROUTES.values(), WEBHOOK_ROUTE]
    return {r.task: {"queue": r.queue} for r in routes}
