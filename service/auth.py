"""Authentication: API keys (``Authorization: Bearer psfa_...`` or ``X-API-Key``) and the dashboard's
signed session cookie ``psfa_session``.

Keys are stored as SHA-256 hashes. A session cookie (itsdangerous, signed with ``settings.secret_key``)
holds the key id, a random session id ``sid`` and a CSRF token; unsafe methods authenticated by the
cookie need the header ``X-CSRF-Token`` equal to that token. Signing out records the ``sid`` in the
registry's ``revoked_sessions`` until the cookie would have expired, so a copy of the cookie is refused
by every API process. Every route takes a :class:`Principal` and scopes its queries by
``principal.tenant_id``.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import hmac
import secrets
import threading
import time
from dataclasses import dataclass, field

from fastapi import Depends, Request, Response
from fastapi.security import APIKeyHeader, HTTPAuthorizationCredentials, HTTPBearer
from itsdangerous import BadSignature, URLSafeTimedSerializer
from sqlalchemy import delete, select
from starlette.concurrency import run_in_threadpool
from starlette.requests import HTTPConnection

from psfa.settings import Environment, Settings
from service.domain.problems import Problem
from service.registry.db import Registry
from service.registry.ids import new_id
from service.registry.models import ApiKey, RevokedSession, Tenant, utcnow

KEY_PREFIX = "psfa_"
SESSION_COOKIE = "psfa_session"
CSRF_HEADER = "X-CSRF-Token"
SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
DEFAULT_SCOPES = ("read", "write")
ADMIN_SCOPES = ("read", "write", "admin")
_LAST_USED_EVERY = dt.timedelta(minutes=1)

_bearer = HTTPBearer(auto_error=False, description="An API key `psfa_...`")
_api_key_header = APIKeyHeader(name="X-API-Key", auto_error=False, description="An API key `psfa_...`")


@dataclass(frozen=True)
class Principal:
    """Who is calling. ``is_admin`` keys may read across tenants (the dashboard)."""

    tenant_id: str
    key_id: str
    scopes: tuple[str, ...]
    is_admin: bool
    via: str = field(default="key", compare=False)
    """``key`` (header) or ``session`` (cookie)."""

    def has(self, scope: str) -> bool:
        return self.is_admin or scope in self.scopes


def hash_key(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


def generate_key() -> str:
    return KEY_PREFIX + secrets.token_urlsafe(30)


def create_key(registry: Registry, tenant_id: str, name: str = "", is_admin: bool = False,
               scopes: tuple[str, ...] | None = None) -> tuple[str, ApiKey]:
    """Create an API key for an existing tenant. Returns the secret (shown once) and the row."""
    secret = generate_key()
    row = ApiKey(id=new_id("key"), tenant_id=tenant_id, name=name, key_hash=hash_key(secret),
                 prefix=secret[:12], scopes=list(scopes or (ADMIN_SCOPES if is_admin else DEFAULT_SCOPES)),
                 is_admin=is_admin)
    with registry.session() as s:
        s.add(row)
    return secret, row


def create_tenant(registry: Registry, name: str, tenant_id: str | None = None) -> Tenant:
    row = Tenant(id=tenant_id or new_id("ten"), name=name)
    with registry.session() as s:
        s.add(row)
    return row


def bootstrap_dev_keys(registry: Registry, settings: Settings) -> dict[str, str] | None:
    """On the first start in development: an ``admin`` tenant with an admin key and a ``demo`` tenant
    with a normal key. Returns ``{"admin": secret, "demo": secret}`` once, None when keys exist."""
    if settings.env is not Environment.development or not settings.bootstrap_dev_keys:
        return None
    with registry.session() as s:
        if s.scalar(select(ApiKey.id).limit(1)) is not None:
            return None
    create_tenant(registry, "Administrators", "admin")
    create_tenant(registry, "Demo", "demo")
    admin, _ = create_key(registry, "admin", "bootstrap admin", is_admin=True)
    demo, _ = create_key(registry, "demo", "bootstrap demo")
    return {"admin": admin, "demo": demo}


def lookup_key(registry: Registry, secret: str) -> ApiKey | None:
    """The live key row for a secret, or None."""
    if not secret.startswith(KEY_PREFIX) or len(secret) > 200:
        return None
    with registry.session() as s:
        row = s.scalar(select(ApiKey).where(ApiKey.key_hash == hash_key(secret), ApiKey.revoked_at.is_(None)))
        if row is not None and (row.last_used_at is None or utcnow() - row.last_used_at > _LAST_USED_EVERY):
            row.last_used_at = utcnow()
        return row


class KeyCache:
    """Validated keys for ``ttl_s`` seconds (one per app, on ``app.state.key_cache``): saves a registry
    query per request. A revocation through this process drops the entry at once; other processes see
    it within ``ttl_s`` (``PSFA_AUTH_CACHE_S``; 0 disables the cache)."""

    def __init__(self, ttl_s: float, max_entries: int = 10_000) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: dict[str, tuple[float, Principal]] = {}
        self._lock = threading.Lock()

    def get(self, key_hash: str) -> Principal | None:
        if self.ttl_s <= 0:
            return None
        with self._lock:
            hit = self._entries.get(key_hash)
            if hit is None or hit[0] < time.monotonic():
                self._entries.pop(key_hash, None)
                return None
            return hit[1]

    def put(self, key_hash: str, principal: Principal) -> None:
        if self.ttl_s <= 0:
            return
        with self._lock:
            if len(self._entries) >= self.max_entries:
                self._entries.clear()
            self._entries[key_hash] = (time.monotonic() + self.ttl_s, principal)

    def drop_key_id(self, key_id: str) -> None:
        with self._lock:
            for h in [h for h, (_, p) in self._entries.items() if p.key_id == key_id]:
                del self._entries[h]


def _principal(row: ApiKey, via: str) -> Principal:
    return Principal(row.tenant_id, row.id, tuple(row.scopes or ()), bool(row.is_admin), via)


def _serializer(settings: Settings) -> URLSafeTimedSerializer:
    return URLSafeTimedSerializer(settings.secret_key, salt="psfa-session")


def issue_session(response: Response, key: ApiKey | Principal, settings: Settings) -> str:
    """Set the ``psfa_session`` cookie for a validated key; returns the CSRF token it holds."""
    key_id = key.key_id if isinstance(key, Principal) else key.id
    csrf = secrets.token_urlsafe(24)
    value = _serializer(settings).dumps({"kid": key_id, "sid": secrets.token_urlsafe(24), "csrf": csrf})
    response.set_cookie(SESSION_COOKIE, value, max_age=settings.session_max_age_s, httponly=True,
                        samesite="lax", secure=settings.env is Environment.production, path="/")
    return csrf


def clear_session(response: Response) -> None:
    response.delete_cookie(SESSION_COOKIE, path="/")


def read_session(value: str, settings: Settings) -> dict | None:
    """The cookie payload ``{"kid", "sid", "csrf"}`` if the signature is good and it has not expired
    (says nothing about sign-out: use :func:`load_session`)."""
    try:
        data = _serializer(settings).loads(value, max_age=settings.session_max_age_s)
    except BadSignature:
        return None
    return data if isinstance(data, dict) and {"kid", "sid", "csrf"} <= data.keys() else None


@dataclass(frozen=True)
class SessionCheck:
    """The outcome of :func:`load_session`: the payload and live key row, or why it was refused."""

    data: dict | None = None
    key: ApiKey | None = None
    refused: str | None = None
    """``expired`` (bad signature, too old, or an old cookie without a session id), ``signed-out``,
    ``key-revoked``; None when valid."""


def load_session(registry: Registry, value: str, settings: Settings) -> SessionCheck:
    """Validate a session cookie: signature and age, not signed out, its key not revoked."""
    data = read_session(value, settings)
    if data is None:
        return SessionCheck(refused="expired")
    with registry.session() as s:
        if s.get(RevokedSession, str(data["sid"])) is not None:
            return SessionCheck(data, refused="signed-out")
        row = s.scalar(select(ApiKey).where(ApiKey.id == str(data["kid"]), ApiKey.revoked_at.is_(None)))
    if row is None:
        return SessionCheck(data, refused="key-revoked")
    return SessionCheck(data, row)


def revoke_session(registry: Registry, value: str | None, settings: Settings) -> bool:
    """Record a valid cookie's session id as signed out (until it would expire anyway) and prune the
    expired records. Returns whether a session was revoked; idempotent."""
    data = read_session(value, settings) if value else None
    if data is None:
        return False
    now = utcnow()
    with registry.session() as s:
        s.execute(delete(RevokedSession).where(RevokedSession.expires_at < now))
        if s.get(RevokedSession, str(data["sid"])) is None:
            s.add(RevokedSession(sid=str(data["sid"]), key_id=str(data["kid"]), revoked_at=now,
                                 expires_at=now + dt.timedelta(seconds=settings.session_max_age_s)))
    return True


def end_session(request: Request, response: Response) -> bool:
    """Sign out: revoke the request's session cookie on the server and clear it in the browser."""
    revoked = revoke_session(request.app.state.registry, request.cookies.get(SESSION_COOKIE),
                             request.app.state.settings)
    clear_session(response)
    return revoked


_SESSION_REFUSALS = {"expired": "the session expired; sign in again",
                     "signed-out": "the session was signed out; sign in again",
                     "key-revoked": "the session's key was revoked"}


_NO_CREDENTIALS = "send an API key: Authorization: Bearer psfa_... or X-API-Key"


def _unauthorized(detail: str) -> Problem:
    return Problem("unauthorized", detail, headers={"WWW-Authenticate": 'Bearer realm="psfa"'})


def cached_principal(request: Request, secret: str) -> Principal | None:
    """The principal of an API key validated within ``PSFA_AUTH_CACHE_S`` by this process, else None."""
    cache: KeyCache | None = getattr(request.app.state, "key_cache", None)
    return cache.get(hash_key(secret.strip())) if cache is not None else None


def _key_principal(request: HTTPConnection, secret: str) -> Principal:
    """The principal of an API key: from the cache, else from the registry (then cached); 401 if none."""
    registry: Registry = request.app.state.registry
    cache: KeyCache | None = getattr(request.app.state, "key_cache", None)
    digest = hash_key(secret)
    cached = cache.get(digest) if cache is not None else None
    if cached is not None:
        return cached
    row = lookup_key(registry, secret)
    if row is None:
        raise _unauthorized("the API key is not valid")
    principal = _principal(row, "key")
    if cache is not None:
        cache.put(digest, principal)
    return principal


async def authenticate(
    request: Request,
    bearer: HTTPAuthorizationCredentials | None = Depends(_bearer),
    api_key: str | None = Depends(_api_key_header),
) -> Principal:
    """The FastAPI dependency every /v1 route uses: API key header first, then the session cookie.
    A key validated recently (:class:`KeyCache`) is answered on the event loop; registry lookups run in
    the thread pool."""
    secret = (bearer.credentials if bearer else None) or api_key
    if secret:
        secret = secret.strip()
        cached = cached_principal(request, secret)
        if cached is not None:
            return cached
        return await run_in_threadpool(_key_principal, request, secret)
    if request.cookies.get(SESSION_COOKIE):
        return await run_in_threadpool(_cookie_principal, request)
    raise _unauthorized(_NO_CREDENTIALS)


def _cookie_principal(request: Request) -> Principal:
    """The principal of the request's session cookie (and its CSRF check), or 401."""
    registry: Registry = request.app.state.registry
    settings: Settings = request.app.state.settings
    cookie = request.cookies.get(SESSION_COOKIE)
    if cookie:
        check = load_session(registry, cookie, settings)
        if check.refused is not None:
            raise _unauthorized(_SESSION_REFUSALS[check.refused])
        data, row = check.data, check.key
        assert data is not None and row is not None  # not refused: both are set
        if request.method not in SAFE_METHODS:
            sent = request.headers.get(CSRF_HEADER, "")
            if not sent or not hmac.compare_digest(sent, str(data["csrf"])):
                raise Problem("csrf-failed", f"send the session's CSRF token in {CSRF_HEADER}")
        return _principal(row, "session")
    raise _unauthorized(_NO_CREDENTIALS)


def require(scope: str):
    """A dependency that demands a scope (``read``, ``write``, ``admin``)."""

    async def _dep(principal: Principal = Depends(authenticate)) -> Principal:
        if not principal.has(scope):
            raise Problem("forbidden", f"this key lacks the {scope!r} scope")
        return principal

    return _dep


async def require_admin(principal: Principal = Depends(authenticate)) -> Principal:
    if not principal.is_admin:
        raise Problem("forbidden", "admin keys only")
    return principal
