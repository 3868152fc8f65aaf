"""Admin: tenants and API keys; the webhook secret of the caller's tenant."""

from __future__ import annotations

import datetime as dt
from typing import Annotated

from fastapi import APIRouter, Depends, Header, Request
from pydantic import BaseModel, Field
from sqlalchemy import select

from service import idempotency
from service.auth import ADMIN_SCOPES, DEFAULT_SCOPES, Principal, generate_key, hash_key, require, require_admin
from service.deps import get_registry, get_settings
from service.domain.problems import Problem
from service.registry.ids import new_id
from service.registry.models import ApiKey, Tenant, utcnow
from service.schemas.common import PROBLEM_RESPONSES
from service.webhooks import tenant_secret

router = APIRouter(prefix="/v1", tags=["admin"], responses=PROBLEM_RESPONSES)


class TenantIn(BaseModel):
    name: str = Field(min_length=1, max_length=200)


class TenantOut(BaseModel):
    id: str
    name: str
    created_at: dt.datetime


class KeyIn(BaseModel):
    name: str = Field(default="", max_length=200)
    admin: bool = False


class KeyOut(BaseModel):
    id: str
    tenant_id: str
    name: str
    prefix: str
    scopes: list[str]
    is_admin: bool
    created_at: dt.datetime
    revoked_at: dt.datetime | None = None
    last_used_at: dt.datetime | None = None


class KeyCreated(KeyOut):
    secret: str = Field(description="The API key itself; shown only in this response")


class TenantCreated(BaseModel):
    tenant: TenantOut
    key: KeyCreated


class WebhookSecret(BaseModel):
    secret: str
    signature_header: str = "PSFA-Signature"
    scheme: str = "t=<unix seconds>,v1=hex(HMAC-SHA256(secret, '<PSFA-Webhook-Id>.<t>.<body>'))"


def _key_out(row: ApiKey, cls=KeyOut, **extra):
    return cls(id=row.id, tenant_id=row.tenant_id, name=row.name, prefix=row.prefix, scopes=list(row.scopes),
               is_admin=row.is_admin, created_at=row.created_at, revoked_at=row.revoked_at,
               last_used_at=row.last_used_at, **extra)


def _new_key(tenant_id: str, name: str, is_admin: bool = False) -> tuple[str, ApiKey]:
    """A fresh API key row (not yet added to a session) and its secret, shown once and stored hashed."""
    secret = generate_key()
    row = ApiKey(id=new_id("key"), tenant_id=tenant_id, name=name, key_hash=hash_key(secret), prefix=secret[:12],
                 scopes=list(ADMIN_SCOPES if is_admin else DEFAULT_SCOPES), is_admin=is_admin, created_at=utcnow())
    return secret, row


def _already_created(replay: idempotency.Replay) -> Problem:
    """409 for a replayed key-creating request: the secret was shown once and is not stored, so the
    answer cannot be repeated; ``resource_id`` names what the first request created."""
    return Problem("conflict", f"this {replay.resource_type.replace('_', ' ')} was already created with this "
                               "Idempotency-Key; its key secret is shown only once",
                   resource_type=replay.resource_type, resource_id=replay.resource_id)


@router.post("/tenants", operation_id="createTenant", status_code=201, response_model=TenantCreated)
def create_tenant_route(body: TenantIn, principal: Principal = Depends(require_admin), registry=Depends(get_registry),
                        idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None
                        ) -> TenantCreated:
    """Create a tenant and its first API key (admin)."""
    # tenant, key and idempotency record commit in one transaction (idempotency.claim)
    key = idempotency.check_key(idempotency_key)
    fp = idempotency.fingerprint("createTenant", body.model_dump())
    tenant = Tenant(id=new_id("ten"), name=body.name, created_at=utcnow())
    secret, row = _new_key(tenant.id, "first key")
    try:
        with idempotency.claim(registry, principal.tenant_id, key, "createTenant", fp, "tenant", tenant.id, 201) as s:
            s.add(tenant)
            s.flush()
            s.add(row)
    except idempotency.Replayed as e:
        raise _already_created(e.replay) from None
    return TenantCreated(tenant=TenantOut(id=tenant.id, name=tenant.name, created_at=tenant.created_at),
                         key=_key_out(row, KeyCreated, secret=secret))


@router.get("/tenants", operation_id="listTenants", response_model=list[TenantOut])
def list_tenants(principal: Principal = Depends(require_admin), registry=Depends(get_registry)) -> list[TenantOut]:
    with registry.session() as s:
        return [TenantOut(id=t.id, name=t.name, created_at=t.created_at)
                for t in s.scalars(select(Tenant).order_by(Tenant.id))]


@router.post("/tenants/{tenant_id}/keys", operation_id="createApiKey", status_code=201, response_model=KeyCreated)
def create_key_route(tenant_id: str, body: KeyIn, principal: Principal = Depends(require_admin),
                     registry=Depends(get_registry),
                     idempotency_key: Annotated[str | None, Header(alias="Idempotency-Key")] = None) -> KeyCreated:
    """Create another API key for a tenant (admin). A replayed Idempotency-Key answers 409: the secret
    is shown only once and never stored."""
    # key and idempotency record commit in one transaction (idempotency.claim)
    key = idempotency.check_key(idempotency_key)
    fp = idempotency.fingerprint("createApiKey", [tenant_id, body.model_dump()])
    secret, row = _new_key(tenant_id[:40], body.name, is_admin=body.admin)
    try:
        with idempotency.claim(registry, principal.tenant_id, key, "createApiKey", fp, "api_key", row.id, 201) as s:
            if s.get(Tenant, tenant_id[:40]) is None:
                raise Problem("not-found", f"no tenant {tenant_id!r}")
            s.add(row)
    except idempotency.Replayed as e:
        raise _already_created(e.replay) from None
    return _key_out(row, KeyCreated, secret=secret)


@router.get("/keys", operation_id="listApiKeys", response_model=list[KeyOut])
def list_keys(principal: Principal = Depends(require("read")), registry=Depends(get_registry)) -> list[KeyOut]:
    """Keys of the caller's tenant (admins: all), without secrets."""
    with registry.session() as s:
        q = select(ApiKey).order_by(ApiKey.id)
        if not principal.is_admin:
            q = q.where(ApiKey.tenant_id == principal.tenant_id)
        return [_key_out(r) for r in s.scalars(q)]


@router.post("/keys/{key_id}/revoke", operation_id="revokeApiKey", response_model=KeyOut)
def revoke_key(key_id: str, request: Request, principal: Principal = Depends(require("write")),
               registry=Depends(get_registry)) -> KeyOut:
    """Revoke a key of the caller's tenant (admins: any key)."""
    with registry.session() as s:
        row = s.get(ApiKey, key_id[:40])
        if row is None or (not principal.is_admin and row.tenant_id != principal.tenant_id):
            raise Problem("not-found", f"no key {key_id!r}")
        row.revoked_at = row.revoked_at or utcnow()
        out = _key_out(row)
    request.app.state.key_cache.drop_key_id(key_id)  # after the commit: no request can re-cache it
    return out


@router.get("/webhooks/secret", operation_id="getWebhookSecret", response_model=WebhookSecret)
def webhook_secret(principal: Principal = Depends(require("read")), settings=Depends(get_settings)) -> WebhookSecret:
    """The secret that signs this tenant's webhooks."""
    return WebhookSecret(secret=tenant_secret(settings, principal.tenant_id))
