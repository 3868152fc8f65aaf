"""The Celery app routes every task by the one table of service/domain/routing.py."""

from __future__ import annotations

import pytest

from psfa.settings import Settings
from service.domain.routing import DEFAULT_QUEUE, JOB_ROUTES, QUEUES, WEBHOOK_ROUTE, queue_for_kind, task_for_kind
from worker.celery_app import create_celery_app


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    return create_celery_app(Settings(data_dir=tmp_path_factory.mktemp("celery")), register=True)


def test_the_table() -> None:
    assert {k: (r.task, r.queue) for k, r in JOB_ROUTES.items()} == {"enroll": ("psfa.enroll", "train"),
                                                                     "animate": ("psfa.animate", "cpu")}
    assert (WEBHOOK_ROUTE.task, WEBHOOK_ROUTE.queue) == ("psfa.deliver_webhook", "cpu")
    assert QUEUES == ("cpu", "train") and DEFAULT_QUEUE == "cpu"
    assert {r.queue for r in (*JOB_ROUTES.values(), WEBHOOK_ROUTE)} <= set(QUEUES)


def test_the_celery_app_routes_agree_with_the_table(app) -> None:
    routes = [*JOB_ROUTES.values(), WEBHOOK_ROUTE]
    assert app.conf.task_routes == {r.task: {"queue": r.queue} for r in routes}
    assert [q.name for q in app.conf.task_queues] == list(QUEUES)
    assert app.conf.task_default_queue == DEFAULT_QUEUE
    for r in routes:  # what Celery itself decides for a message of the task
        assert app.amqp.router.route({}, r.task)["queue"].name == r.queue


def test_every_routed_task_is_registered_under_its_name(app) -> None:
    names = {t.name for t in app.psfa_tasks.values()}  # (app.tasks would finalize the app: shared tasks too)
    assert names == {r.task for r in (*JOB_ROUTES.values(), WEBHOOK_ROUTE)}
    assert {kind: app.psfa_tasks[kind].name for kind in JOB_ROUTES} == {k: task_for_kind(k) for k in JOB_ROUTES}
    assert app.psfa_tasks["deliver_webhook"].name == WEBHOOK_ROUTE.task
    assert queue_for_kind("enroll") == "train" and queue_for_kind("animate") == "cpu"
