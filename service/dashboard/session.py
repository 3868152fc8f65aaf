"""Page authentication for the dashboard: the ``psfa_session`` cookie (see service/auth.py) read on
page loads, a double-submit cookie against login CSRF, and form CSRF checks.

Pages get their session through a dependency, :func:`admin_page_session` (``/admin``: admin keys) or
:func:`app_page_session` (``/app``); without one they raise :class:`LoginRequired`, which the handler
:func:`install` registers answers with a 303 to the area's login page (``?next=`` the page asked for).

API calls the pages make go to /v1 with the same cookie and the header ``X-CSRF-Token``
(service.auth.authenticate checks it); the server-rendered forms (log in, log out) carry the token
in a hidden field that is checked here.
"""

from __future__ import annotations

import hmac
import secrets
from dataclasses import dataclass
from urllib.parse import quote

from fastapi import FastAPI, Request, Response
from fastapi.responses import RedirectResponse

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


class LoginRequired(Exception):
    """A page of ``area`` (``admin`` or ``app``) was asked for without a session that may see it."""

    def __init__(self, area: str) -> None:
        super().__init__(f"sign in to /{area}")
        self.area = area


def admin_page_session(request: Request) -> PageSession:
    """Dependency of the ``/admin`` pages: the signed-in session of an admin key, else
    :class:`LoginRequired` (a tenant's session is no admin one)."""
    ps = page_session(request)
    if ps is None or not ps.principal.is_admin:
        raise LoginRequired("admin")
    return ps


def app_page_session(request: Request) -> PageSession:
    """Dependency of the ``/app`` pages: the signed-in session, else :class:`LoginRequired`."""
    ps = page_session(request)
    if ps is None:
        raise LoginRequired("app")
    return ps


def login_redirect(request: Request, area: str) -> RedirectResponse:
    """303 to the area's login page, which comes back to the page asked for (path and query)."""
    target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
    return RedirectResponse(f"/{area}/login?next={quote(target)}", status_code=303)


async def _login_required(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, LoginRequired)  # registered for this class only
    return login_redirect(request, exc.area)


def install(app: FastAPI) -> None:
    """Answer :class:`LoginRequired` from the page dependencies with the login redirect."""
    app.add_exception_handler(LoginRequired, _login_required)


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
