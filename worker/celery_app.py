"""The Celery app, built from Settings: explicit queues and routes, JSON only, late acks.

Queues: ``train`` (enroll: tracking + training + style extraction + preview) and ``cpu`` (animate:
inference, exports and rendering; webhook deliveries), routed by service/domain/routing.py. Start a
worker with ``python -m worker``.
"""

from __future__ import annotations

from celery import Celery
from kombu import Queue

from psfa.settings import Settings, get_settings
from service.domain.routing import DEFAULT_QUEUE, QUEUES, celery_task_routes

#: how often a worker looks for messages of the embedded filesystem broker (a listing of one folder):
#: a queued job waits half of it on average (0.2 s before issue 19)
EMBEDDED_POLL_S = 0.05


def broker_options(settings: Settings) -> dict:
    if settings.uses_embedded_broker:
        folder = settings.broker_dir
        for sub in ("queue", "processed", "control"):
            (folder / sub).mkdir(parents=True, exist_ok=True)
        # one folder in and out: every process on this host sees the same queue files
        return {"data_folder_in": str(folder / "queue"), "data_folder_out": str(folder / "queue"),
                "processed_folder": str(folder / "processed"), "store_processed": False,
                "control_folder": str(folder / "control"), "polling_interval": EMBEDDED_POLL_S}
    opts: dict = {"visibility_timeout": settings.broker_visibility_timeout_s}
    if settings.broker_key_prefix:
        opts["global_keyprefix"] = settings.broker_key_prefix
    return opts


def create_celery_app(settings: Settings | None = None, register: bool = True) -> Celery:
    settings = settings or get_settings()
    app = Celery("psfa", broker=settings.resolved_broker_url, set_as_current=False)
    app.conf.update(
        broker_transport_options=broker_options(settings),
        broker_connection_retry_on_startup=True,
        task_serializer="json", result_serializer="json", accept_content=["json"],
        task_ignore_result=True, result_backend=None,
        task_queues=[Queue(q, routing_key=q) for q in QUEUES], task_default_queue=DEFAULT_QUEUE,
        task_routes=celery_task_routes(),
        task_acks_late=True, task_reject_on_worker_lost=True, worker_prefetch_multiplier=1,
        task_soft_time_limit=settings.task_soft_time_limit_s, task_time_limit=settings.task_time_limit_s,
        worker_hijack_root_logger=False, worker_send_task_events=False, task_send_sent_event=False,
        # a lost broker connection (Redis restarting) does not stop running jobs: Celery would SIGTERM
        # them, and a pool process can swallow that SystemExit (seen inside an import) and hang with
        # its job's lease still renewed. The job finishes; the message redelivered later is refused
        # by the claim (the job is finished), so it runs once.
        worker_cancel_long_running_tasks_on_connection_loss=False,
    )
    if settings.uses_embedded_broker:  # kombu's filesystem transport, with atomic message files
        from worker.fs_broker import TRANSPORT

        app.conf.broker_transport = TRANSPORT
    app.psfa_settings = settings  # read by the tasks and the heartbeat step
    if register:
        from worker import warm
        from worker.heartbeat import HeartbeatStep
        from worker.tasks import register_tasks

        register_tasks(app)
        app.steps["worker"].add(HeartbeatStep)
        warm.install(app)  # pool processes load their models at start
    return app
