"""Page authentication for the dashboard: the ``psfa_session`` cookie (see service/auth.py) read on
page loads, a double-submit cookie against login CSRF, and form CSRF checks.

API calls the pages make go to /v1 with the same cookie and the header ``X-CSRF-Token``
(service.auth.authenticate checks it); the server-rendered forms (log in, log out) carry the token
in a hidden field that is checked here.
"""

from __future__ import annotations

import hmac
import secrets
from dataclasses import dataclass

from fastapi import Request, Response

from psfa.settings import Environment, Settings
from service.auth import SESSION_COOKIE, Principal, load_session
from service.registry.db import Registry
from service.registry.models import Tenant

LOGIN_CSRF_COOKIE = "psfa_login_csrf"


@dataclass(frozen=True)
class PageSession:
    """Who is looking at a page, and the CSRF token their scripts and forms must send."""

    principal: Principal
    csrf: str
    tenant_name: str
    key_name: str


def page_session(request: Request) -> PageSession | None:
    """The signed-in key behind the request's session cookie, or None (expired, signed out, key revoked,
    absent)."""
    cookie = request.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    settings: Settings = request.app.state.settings
    registry: Registry = request.app.state.registry
    check = load_session(registry, cookie, settings)
    if check.refused is not None:
        return None
    data, row = check.data, check.key
    assert data is not None and row is not None  # not refused: both are set
    with registry.session() as s:
        tenant = s.get(Tenant, row.tenant_id)
        principal = Principal(row.tenant_id, row.id, tuple(row.scopes or ()), bool(row.is_admin), "session")
        return PageSession(principal, str(data["csrf"]), tenant.name if tenant else row.tenant_id, row.name)


def csrf_matches(sent: str | None, expected: str | None) -> bool:
    return bool(sent) and bool(expected) and hmac.compare_digest(str(sent), str(expected))


def login_token(request: Request) -> str:
    """The login form's token: the browser's pre-session cookie if it has one, else a new one."""
    token = request.cookies.get(LOGIN_CSRF_COOKIE)
    return token if token and len(token) <= 100 else secrets.token_urlsafe(24)


def set_login_cookie(request: Request, response: Response, token: str) -> None:
    settings: Settings = request.app.state.settings
    response.set_cookie(LOGIN_CSRF_COOKIE, token, max_age=3600, httponly=True, samesite="strict",
                        secure=settings.env is Environment.production, path="/")
