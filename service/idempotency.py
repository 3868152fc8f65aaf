"""``Idempotency-Key`` for POSTs: the same key with the same request returns the resource the first
request created; the same key with another request is a 422 ``idempotency-key-reused``.

The fingerprint covers the operation and the request content (for uploads, the SHA-256 of the file).

Races: :func:`claim` inserts the record first, in the same transaction as the resource it names, so the
unique ``(tenant_id, key)`` index picks one winner. Concurrent requests with the same key wait for that
transaction (SQLite's write lock, PostgreSQL's unique-index lock), fail on the index, keep nothing of
their own and raise :class:`Replayed` with what the winner created; a different body gets the 422.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from sqlalchemy import select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from service.domain.problems import Problem
from service.registry.db import Registry
from service.registry.models import IdempotencyRecord

MAX_KEY_LENGTH = 200


@dataclass(frozen=True)
class Replay:
    """What the first request with a key created."""

    resource_type: str
    resource_id: str
    status_code: int


def fingerprint(operation: str, payload: Any) -> str:
    """SHA-256 of the operation and its request content."""
    return hashlib.sha256(json.dumps([operation, payload], sort_keys=True, default=str).encode()).hexdigest()


def check_key(key: str | None) -> str | None:
    """The stripped header value, None when absent; 400 when empty, too long or not printable."""
    if key is None:
        return None
    key = key.strip()
    if not key or len(key) > MAX_KEY_LENGTH or not key.isprintable():
        raise Problem("bad-request", f"Idempotency-Key must be 1-{MAX_KEY_LENGTH} printable characters")
    return key


def lookup(registry: Registry, tenant_id: str, key: str | None, operation: str, request_hash: str) -> Replay | None:
    """The committed record of ``key`` (None when absent); 422 when it was used for another request."""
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
    """Add the record to ``session`` (the same transaction that creates the resource); see :func:`claim`."""
    if key is None:
        return
    session.add(IdempotencyRecord(tenant_id=tenant_id, key=key, operation=operation, request_hash=request_hash,
                                  resource_type=resource_type, resource_id=resource_id, status_code=status_code))


class Replayed(Exception):
    """Another request with the same key and request committed first; ``replay`` names its resource."""

    def __init__(self, replay: Replay) -> None:
        super().__init__(f"{replay.resource_type} {replay.resource_id} was created with this Idempotency-Key")
        self.replay = replay


@contextmanager
def claim(registry: Registry, tenant_id: str, key: str | None, operation: str, request_hash: str,
          resource_type: str, resource_id: str, status_code: int) -> Iterator[Session]:
    """A session whose transaction first claims ``key``, then takes the caller's rows; all commit together
    or not at all. Raises :class:`Replayed` when another request with the key won (nothing of this one is
    kept), or the 422 ``idempotency-key-reused`` when it won with another request. Without a key, a plain
    session."""
    try:
        with registry.session() as s:
            record(s, tenant_id, key, operation, request_hash, resource_type, resource_id, status_code)
            s.flush()  # the claim comes first: a concurrent claimant waits here until this transaction ends
            yield s
    except IntegrityError:
        replay = lookup(registry, tenant_id, key, operation, request_hash)
        if replay is None:  # not the key's unique index: a real integrity error
            raise
        raise Replayed(replay) from None
