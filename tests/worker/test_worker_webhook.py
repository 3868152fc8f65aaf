"""Webhook delivery against a real local HTTP receiver: signature, retry on 5xx, stop on 4xx."""

from __future__ import annotations

import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import pytest

from psfa.settings import Settings
from service.registry.db import Registry
from service.registry.models import Job, Tenant, WebhookDelivery
from service.storage.local import LocalStorage
from service.webhooks import tenant_secret, verify
from worker.context import WorkerContext
from worker.webhook import backoff_s, deliver, schedule_delivery


@pytest.fixture()
def receiver():
    state = {"codes": [], "got": []}

    class Hook(BaseHTTPRequestHandler):
        def do_POST(self):
            body = self.rfile.read(int(self.headers["Content-Length"]))
            state["got"].append((dict(self.headers), body))
            self.send_response(state["codes"].pop(0) if state["codes"] else 200)
            self.end_headers()

        def log_message(self, *a):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Hook)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    state["url"] = f"http://127.0.0.1:{server.server_port}/hook"
    yield state
    server.shutdown()


@pytest.fixture()
def ctx(tmp_path):
    settings = Settings(data_dir=tmp_path, webhook_max_attempts=3)
    reg = Registry(settings.resolved_database_url)
    reg.upgrade()
    with reg.session() as s:
        s.add(Tenant(id="t", name="t"))
    yield WorkerContext(settings, reg, LocalStorage(tmp_path / "a"))
    reg.dispose()


def _finished_job(ctx, url: str, status: str = "succeeded") -> str:
    with ctx.registry.session() as s:
        s.add(Job(id="job_w", tenant_id="t", kind="animate", status=status, webhook_url=url, input={}))
    return "job_w"


def test_signed_delivery_retries_5xx(ctx, receiver) -> None:
    receiver["codes"] = [503]
    did = schedule_delivery(ctx, _finished_job(ctx, receiver["url"]))
    assert schedule_delivery(ctx, "job_w") is None  # one delivery per job
    first = deliver(ctx, did)
    assert first.retry and first.status == "pending" and first.retry_in_s == backoff_s(1)
    second = deliver(ctx, did)
    assert second.status == "delivered" and not second.retry
    headers, body = receiver["got"][1]
    assert verify(tenant_secret(ctx.settings, "t"), did, headers["PSFA-Signature"], body)
    assert not verify(tenant_secret(ctx.settings, "other"), did, headers["PSFA-Signature"], body)
    assert deliver(ctx, did).status == "delivered" and len(receiver["got"]) == 2  # never sent twice


def test_4xx_stops_and_attempts_are_capped(ctx, receiver) -> None:
    receiver["codes"] = [410]
    did = schedule_delivery(ctx, _finished_job(ctx, receiver["url"], "failed"))
    r = deliver(ctx, did)
    assert r.status == "failed" and not r.retry and len(receiver["got"]) == 1
    with ctx.registry.session() as s:
        row = s.get(WebhookDelivery, did)
        assert row.event == "job.failed" and row.last_status_code == 410


def test_unreachable_url_retries_until_the_cap(ctx) -> None:
    did = schedule_delivery(ctx, _finished_job(ctx, "http://127.0.0.1:9/nothing"))
    results = [deliver(ctx, did) for _ in range(3)]
    assert [r.retry for r in results] == [True, True, False] and results[-1].status == "failed"
