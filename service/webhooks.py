"""Webhooks: a POST to the caller's URL when a job reaches a terminal state.

Signed like this (documented in docs/api.md): header ``PSFA-Signature: t=<unix ts>,v1=<hex>`` where
``hex = HMAC-SHA256(secret, f"{delivery_id}.{t}.{body}")`` and ``PSFA-Webhook-Id: <delivery_id>``.
The secret is per tenant (``GET /v1/webhooks/secret``), derived from ``settings.secret_key``.
Retried with exponential backoff on network errors and 5xx; a 4xx stops retries.

Addresses: outside development a webhook host must resolve only to globally routable addresses
(``ipaddress.is_global``: no private, loopback, link-local, shared 100.64.0.0/10, reserved, multicast,
nor an IPv6 form embedding such an IPv4 address). The API checks at request time; the worker checks
again at delivery and connects to the very address it checked (:func:`checked_addresses` resolves
once, :func:`pin` puts that address in the URL and keeps the name in ``Host`` and TLS SNI), so a
second DNS answer (rebinding) cannot send the POST elsewhere.
"""

from __future__ import annotations

import hashlib
import hmac
import ipaddress
import json
import socket
import time
from dataclasses import dataclass
from urllib.parse import urlparse, urlunparse

from psfa.settings import Environment, Settings
from service.domain.problems import Problem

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


class WebhookAddressError(Exception):
    """The webhook URL cannot be used: not http(s), its host does not resolve (``retryable``), or it
    resolves to an address this deployment refuses."""

    def __init__(self, message: str, retryable: bool = False) -> None:
        super().__init__(message)
        self.retryable = retryable


_NAT64 = ipaddress.ip_network("64:ff9b::/96")


def is_public_address(address: str) -> bool:
    """Whether ``address`` is globally routable unicast: ``is_global`` and not multicast, also for the
    IPv4 address inside IPv4-mapped, 6to4, Teredo and NAT64 IPv6 forms."""
    ip = ipaddress.ip_address(address.split("%", 1)[0])
    if not ip.is_global or ip.is_multicast:
        return False
    if isinstance(ip, ipaddress.IPv6Address):
        embedded = [ip.ipv4_mapped, ip.sixtofour, *(ip.teredo or ())]
        if ip in _NAT64:
            embedded.append(ipaddress.IPv4Address(int(ip) & 0xFFFFFFFF))
        return all(is_public_address(str(v4)) for v4 in embedded if v4 is not None)
    return True


def address_allowed(address: str, settings: Settings) -> bool:
    """Development delivers anywhere (a receiver on localhost); elsewhere only public addresses."""
    return settings.env is Environment.development or is_public_address(address)


def _parse(url: str) -> tuple[str, str, int]:
    """``(scheme, host, port)`` of an http(s) URL; raises WebhookAddressError."""
    try:
        parsed = urlparse(url)
        port = parsed.port
    except ValueError:
        raise WebhookAddressError("the webhook URL is malformed") from None
    if parsed.scheme not in ("http", "https") or not parsed.hostname:
        raise WebhookAddressError("webhook must be an http:// or https:// URL")
    return parsed.scheme, parsed.hostname, port or (443 if parsed.scheme == "https" else 80)


def resolve(host: str, port: int) -> list[str]:
    """Every address ``host`` resolves to, in the resolver's order, from one lookup."""
    return list(dict.fromkeys(str(ai[4][0]) for ai in socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)))


def checked_addresses(url: str, settings: Settings) -> list[str]:
    """Resolve the URL's host once and check every address it resolves to (one refused address refuses
    the URL). Returns the addresses to connect to; raises WebhookAddressError."""
    _, host, port = _parse(url)
    try:
        addresses = resolve(host, port)
    except OSError:
        raise WebhookAddressError(f"webhook host {host!r} does not resolve", retryable=True) from None
    refused = [a for a in addresses if not address_allowed(a, settings)]
    if refused or not addresses:
        raise WebhookAddressError(f"webhook host {host!r} resolves to a non-public address "
                                  f"({', '.join(refused) or 'none'}); webhook URLs must point to a public address")
    return addresses


@dataclass(frozen=True)
class PinnedRequest:
    """Where a delivery connects: ``url`` with the checked address as its host, the original
    ``host_header`` and, for https, the original name for SNI and the certificate check."""

    url: str
    host_header: str
    sni_hostname: str | None


def pin(url: str, address: str) -> PinnedRequest:
    """The request for ``url`` sent to ``address`` (one of :func:`checked_addresses`)."""
    parsed = urlparse(url)
    scheme, host, _ = _parse(url)
    ip = ipaddress.ip_address(address.split("%", 1)[0])
    literal = f"[{address.replace('%', '%25')}]" if ip.version == 6 else address
    original = f"[{host}]" if ":" in host else host
    port = f":{parsed.port}" if parsed.port else ""
    userinfo = parsed.netloc.rpartition("@")[0]
    netloc = (userinfo + "@" if userinfo else "") + literal + port
    sni = host if scheme == "https" and not _is_ip_literal(host) else None
    return PinnedRequest(urlunparse(parsed._replace(netloc=netloc)), original + port, sni)


def _is_ip_literal(host: str) -> bool:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


def check_webhook_url(url: str, settings: Settings) -> str:
    """At request time: http(s) only; outside development every address the host resolves to must be
    public (the worker checks again at delivery, on the address it connects to)."""
    try:
        _parse(url)
        if settings.env is not Environment.development:
            checked_addresses(url, settings)
    except WebhookAddressError as e:
        raise Problem("validation-error", str(e)) from None
    return url
