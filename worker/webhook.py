"""Webhook delivery: one row per (job, event), a signed POST, retries with exponential backoff on
network errors and 5xx (and 408 / 429); any other 4xx stops."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import httpx
from sqlalchemy import select

from service.registry.ids import new_id
from service.registry.models import TERMINAL, Job, WebhookDelivery, utcnow
from service.routes.common import render_job
from service.webhooks import ID_HEADER, SIGNATURE_HEADER, payload, sign, tenant_secret
from worker.context import WorkerContext

log = logging.getLogger(__name__)


@dataclass
class DeliveryResult:
    status: str
    retry: bool = False
    retry_in_s: float = 0.0


def schedule_delivery(ctx: WorkerContext, job_id: str) -> str | None:
    """Create the delivery row of a finished job with a webhook (at most one per job)."""
    with ctx.registry.session() as s:
        job = s.get(Job, job_id)
        if job is None or not job.webhook_url or job.status not in TERMINAL:
            return None
        event = f"job.{job.status}"
        if s.scalar(select(WebhookDelivery.id).where(WebhookDelivery.job_id == job_id)) is not None:
            return None
        row = WebhookDelivery(id=new_id("whd"), tenant_id=job.tenant_id, job_id=job_id, url=job.webhook_url,
                              event=event)
        s.add(row)
        return row.id


def backoff_s(attempt: int) -> float:
    """1, 2, 4, 8 ... seconds, capped at 5 minutes."""
    return float(min(300, 2 ** max(0, attempt - 1)))


def deliver(ctx: WorkerContext, delivery_id: str) -> DeliveryResult:
    with ctx.registry.session() as s:
        row = s.get(WebhookDelivery, delivery_id)
        if row is None or row.status != "pending":
            return DeliveryResult(row.status if row else "missing")
        job = s.get(Job, row.job_id)
        body = payload(row.event, render_job(s, job).model_dump(mode="json")) if job else b"{}"
        url, tenant_id, attempt = row.url, row.tenant_id, row.attempts + 1
    ts = int(time.time())
    headers = {"Content-Type": "application/json", ID_HEADER: delivery_id, "User-Agent": "psfa-webhooks/1",
               SIGNATURE_HEADER: sign(tenant_secret(ctx.settings, tenant_id), delivery_id, ts, body)}
    code, error = None, None
    try:
        r = httpx.post(url, content=body, headers=headers, timeout=ctx.settings.webhook_timeout_s,
                       follow_redirects=False)
        code = r.status_code
    except httpx.HTTPError as e:
        error = f"{type(e).__name__}: {e}"
    retryable = code is None or code >= 500 or code in (408, 429)
    with ctx.registry.session() as s:
        row = s.get(WebhookDelivery, delivery_id)
        row.attempts, row.last_status_code, row.last_error = attempt, code, error
        if code is not None and 200 <= code < 300:
            row.status, row.delivered_at = "delivered", utcnow()
        elif not retryable or attempt >= ctx.settings.webhook_max_attempts:
            row.status = "failed"
        status = row.status
    if status == "pending":
        log.info("webhook %s attempt %d failed (%s); retrying", delivery_id, attempt, code or error)
        return DeliveryResult(status, retry=True, retry_in_s=backoff_s(attempt))
    return DeliveryResult(status)
