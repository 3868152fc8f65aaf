"""Webhook delivery: one row per (job, event), a signed POST, retries with exponential backoff on
network errors and 5xx (and 408 / 429); any other 4xx stops.

The host is resolved once per attempt and every address checked (outside development: public only,
see service/webhooks.py); the POST goes to a checked address with the original name in ``Host`` and
TLS SNI, so DNS rebinding between check and connect cannot reach an internal address. A refused
address fails the delivery without retry.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import httpx
from sqlalchemy import select

from service.domain.envelopes import render_job
from service.registry.ids import new_id
from service.registry.models import TERMINAL, Job, WebhookDelivery, utcnow
from service.webhooks import (
    ID_HEADER,
    SIGNATURE_HEADER,
    WebhookAddressError,
    checked_addresses,
    payload,
    pin,
    sign,
    tenant_secret,
)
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


def post_pinned(url: str, addresses: list[str], body: bytes, headers: dict, timeout_s: float
                ) -> tuple[int | None, str | None]:
    """POST to each checked address in turn until one connects (``Host`` and SNI stay the URL's name;
    no redirects, no new DNS lookup). Returns ``(status code, None)`` or ``(None, error)``."""
    error = "no address"
    with httpx.Client(timeout=timeout_s, follow_redirects=False) as client:
        for address in addresses:
            target = pin(url, address)
            extensions = {"sni_hostname": target.sni_hostname} if target.sni_hostname else None
            try:
                r = client.post(target.url, content=body, headers={**headers, "Host": target.host_header},
                                extensions=extensions)
                return r.status_code, None
            except (httpx.ConnectError, httpx.ConnectTimeout) as e:  # this address is down: try the next one
                error = f"{type(e).__name__}: {e} ({address})"
            except httpx.HTTPError as e:
                return None, f"{type(e).__name__}: {e}"
    return None, error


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
    code, error, retryable = None, None, True
    try:
        addresses = checked_addresses(url, ctx.settings)
    except WebhookAddressError as e:
        error, retryable = f"refused: {e}", e.retryable
        log.warning("webhook %s not sent: %s", delivery_id, e)
    else:
        code, error = post_pinned(url, addresses, body, headers, ctx.settings.webhook_timeout_s)
        retryable = code is None or code >= 500 or code in (408, 429)
    with ctx.registry.session() as s:
        row = s.get(WebhookDelivery, delivery_id)
        if row is None:  # deleted during the attempt (its tenant, say)
            return DeliveryResult("missing")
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
