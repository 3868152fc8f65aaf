"""Webhooks: a POST to the caller's URL when a job reaches a terminal state.

Signed like this (documented in docs/api.md): header ``PSFA-Signature: t=<unix ts>,v1=<hex>`` where
``hex = HMAC-SHA256(secret, f"{delivery_id}.{t}.{body}")`` and ``PSFA-Webhook-Id: <delivery_id>``.
The secret is per tenant (``GET /v1/webhooks/secret``), derived from ``settings.secret_key``.
Retried with exponential backoff on network errors and 5xx; a 4xx stops retries.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import socket
import time
from urllib.parse import urlparse

from psfa.settings import Environment, Settings
from service.problems import Problem

SIGNATURE_HEADER = "PSFA-Signature"
ID_HEADER = "PSFA-Webhook-Id"


def tenant_secret(settings: Settings, tenant_id: str) -> str:
    return hmac.new(settings.secret_key.encode(), f"webhook:{tenant_id}".encode(), hashlib.sha256).hexdigest()


def sign(secret: str, delivery_id: str, timestamp: int, body: bytes) -> str:
    mac = hmac.new(secret.encode(), f"{delivery_id}.{timestamp}.".encode() + body, hashlib.sha256).hexdigest()
    return f"t={timestamp},v1={mac}"


def verify(secret: str, delivery_id: str, header: str, body: bytes, tolerance_s: float = 300.0) -> bool:
    """What a receiver does: recompute the MAC and check the timestamp is recent."""
    try:
        parts = dict(p.split("=", 1) for p in header.split(","))
        ts = int(parts["t"])
    except (ValueError, KeyError):
        return False
    if abs(time.time() - ts) > tolerance_s:
        return False
    return hmac.compare_digest(sign(secret, delivery_id, ts, body), header)


def payload(event: str, job_envelope: dict) -> bytes:
    return json.dumps({"event": event, "job": job_envelope}, sort_keys=True, default=str).encode()


def check_webhook_url(url: str, settings: Settings) -> str:
    """http(s) only; outside development, hosts that resolve to private or loopback addresses are refused."""
    parsed = urlparse(url)
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise Problem("validation-error", "webhook must be an http:// or https:// URL")
    if settings.env is Environment.production:
        try:
            addrs = {ai[4][0] for ai in socket.getaddrinfo(parsed.hostname, parsed.port or 443)}
        except OSError:
            raise Problem("validation-error", f"webhook host {parsed.hostname!r} does not resolve") from None
        for a in addrs:
            ip = ipaddress.ip_address(a.split("%")[0])
            if ip.is_private or ip.is_loopback or ip.is_link_local or ip.is_reserved:
                raise Problem("validation-error", "webhook URLs must point to a public address")
    return url
