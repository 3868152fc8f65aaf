"""Helpers the resource routers share: tenant-scoped lookups (job envelopes: service/domain/envelopes.py)."""

from __future__ import annotations

from typing import TypeVar

from sqlalchemy.orm import Session

from service.auth import Principal
from service.domain.problems import Problem
from service.registry.models import Base

T = TypeVar("T", bound=Base)


def scoped_get(s: Session, model: type[T], obj_id: str, principal: Principal, what: str) -> T:
    """The row if it exists *and* belongs to the caller's tenant (admins: any); else 404 (never 403, so
    ids of other tenants are not disclosed)."""
    row = s.get(model, obj_id) if len(obj_id) <= 40 else None
    if row is None or (not principal.is_admin and getattr(row, "tenant_id") != principal.tenant_id):  # noqa: B009 - not on Base (the bound of T)
        raise Problem("not-found", f"no {what} {obj_id!r}")
    return row
