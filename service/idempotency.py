"""``Idempotency-Key`` for POSTs: the same key with the same request returns the resource the first
request created; the same key with another request is a 422 ``idempotency-key-reused``.

The fingerprint covers the operation and the request content (for uploads, the SHA-256 of the file).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError

from service.problems import Problem
from service.registry.db import Registry
from service.registry.models import IdempotencyRecord

MAX_KEY_LENGTH = 200


@dataclass(frozen=True)
class Replay:
    resource_type: str
    resource_id: str
    status_code: int


def fingerprint(operation: str, payload: Any) -> str:
    return hashlib.sha256(json.dumps([operation, payload], sort_keys=True, default=str).encode()).hexdigest()


def check_key(key: str | None) -> str | None:
    if key is None:
        return None
    key = key.strip()
    if not key or len(key) > MAX_KEY_LENGTH or not key.isprintable():
        raise Problem("bad-request", f"Idempotency-Key must be 1-{MAX_KEY_LENGTH} printable characters")
    return key


def lookup(registry: Registry, tenant_id: str, key: str | None, operation: str, request_hash: str) -> Replay | None:
    if key is None:
        return None
    with registry.session() as s:
        rec = s.scalar(select(IdempotencyRecord).where(IdempotencyRecord.tenant_id == tenant_id,
                                                       IdempotencyRecord.key == key))
    if rec is None:
        return None
    if rec.operation != operation or rec.request_hash != request_hash:
        raise Problem("idempotency-key-reused",
                      "this Idempotency-Key was used for a different request; use a new key")
    return Replay(rec.resource_type, rec.resource_id, rec.status_code)


def record(session, tenant_id: str, key: str | None, operation: str, request_hash: str, resource_type: str,
           resource_id: str, status_code: int) -> None:
    """Add the record to ``session`` (the same transaction that creates the resource)."""
    if key is None:
        return
    session.add(IdempotencyRecord(tenant_id=tenant_id, key=key, operation=operation, request_hash=request_hash,
                                  resource_type=resource_type, resource_id=resource_id, status_code=status_code))


def is_conflict(exc: Exception) -> bool:
    """True when a commit failed because another request stored the same key first."""
    return isinstance(exc, IntegrityError) and "idempotency" in str(exc).lower()
