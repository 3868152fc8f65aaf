"""The dashboard: admin pages at ``/admin`` (admin keys) and a tenant's own page at ``/app``.

Server-rendered Jinja2 pages plus one small script (static/dashboard.js) that talks to the /v1 API
with the session cookie: live progress bars, cancel, upload with progress, animate. No build step and
nothing loaded from the Internet.
"""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from fastapi import APIRouter, Depends, Form, Request
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates

from service.auth import Principal, end_session, issue_session, lookup_key, require, require_admin
from service.dashboard import queries as dq
from service.dashboard.session import (
    LOGIN_CSRF_COOKIE,
    PageSession,
    admin_page_session,
    app_page_session,
    csrf_matches,
    login_token,
    page_session,
    set_login_cookie,
)
from service.dispatch import enqueue
from service.domain.envelopes import render_job
from service.domain.problems import Problem
from service.registry import queries as rq
from service.registry.models import JobStatus
from service.schemas.jobs import JobEnvelope

HERE = Path(__file__).resolve().parent
STATIC = {"dashboard.css": "text/css; charset=utf-8", "dashboard.js": "text/javascript; charset=utf-8"}
STATUSES = [s.value for s in JobStatus]
KINDS = ["enroll", "animate"]
PRESETS = ["tiny", "fast", "paper"]
OUTPUTS = ["mp4", "npz", "glb", "obj", "ply", "arkit"]
JOBS_PAGE = 100


def _fmt_time(value: dt.datetime | None) -> str:
    return value.astimezone(dt.UTC).strftime("%Y-%m-%d %H:%M:%S") if value else ""


def _fmt_size(size: int | None) -> str:
    n: float = int(size or 0)
    for unit in ("B", "KB", "MB", "GB"):
        if n < 1024 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def _fmt_value(v: Any) -> str:
    """A report value for people: numbers to 4 digits, one level of dicts as ``key value · ...``."""
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return " · ".join(f"{k} {_fmt_value(x) if not isinstance(x, (dict, list)) else json.dumps(x, default=str)}"
                          for k, x in v.items())[:600] or "—"
    if isinstance(v, list):
        return ", ".join(_fmt_value(x) if not isinstance(x, (dict, list)) else json.dumps(x, default=str)
                         for x in v)[:600] or "—"
    return str(v)


templates = Jinja2Templates(directory=str(HERE / "templates"))
templates.env.filters.update(time=_fmt_time, size=_fmt_size, value=_fmt_value)
templates.env.globals.update(STATUSES=STATUSES, KINDS=KINDS, PRESETS=PRESETS, OUTPUTS=OUTPUTS)

router = APIRouter(include_in_schema=False)


def _render(request: Request, name: str, ps: PageSession | None, area: str, status_code: int = 200,
            **ctx: Any) -> HTMLResponse:
    ctx.update(ps=ps, area=area, base=f"/{area}", path=request.url.path)
    resp = templates.TemplateResponse(request, name, ctx, status_code=status_code)
    resp.headers["Cache-Control"] = "no-store"
    resp.headers["X-Frame-Options"] = "DENY"
    resp.headers["Content-Security-Policy"] = (
        "default-src 'self'; img-src 'self' data:; media-src 'self' blob:; style-src 'self'; "
        "script-src 'self'; connect-src 'self'; frame-ancestors 'none'; form-action 'self'; base-uri 'none'")
    return resp


def _safe_next(value: str | None, area: str) -> str:
    if value and value.startswith(f"/{area}") and not value.startswith("//") and "\\" not in value:
        return value
    return f"/{area}"


def _not_found(request: Request, ps: PageSession, area: str, what: str) -> HTMLResponse:
    return _render(request, "not_found.html", ps, area, status_code=404, what=what)


# static ---------------------------------------------------------------------------------------------
@router.get("/dashboard-static/{name}")
def static_file(name: str) -> Response:
    if name not in STATIC:
        raise Problem("not-found", f"no static file {name!r}")
    return FileResponse(HERE / "static" / name, media_type=STATIC[name],
                        headers={"Cache-Control": "no-cache"})


@router.get("/dashboard")
def dashboard_root() -> RedirectResponse:
    return RedirectResponse("/admin", status_code=307)


# log in / log out (both areas) ---------------------------------------------------------------------
def _login_page(request: Request, area: str, error: str | None = None, status_code: int = 200,
                next_url: str | None = None) -> HTMLResponse:
    token = login_token(request)
    resp = _render(request, "login.html", None, area, status_code=status_code, error=error, login_csrf=token,
                   next_url=_safe_next(next_url or request.query_params.get("next"), area))
    set_login_cookie(request, resp, token)
    return resp


def _login(request: Request, area: str, api_key: str, csrf_token: str, next_url: str) -> Response:
    if not csrf_matches(csrf_token, request.cookies.get(LOGIN_CSRF_COOKIE)):
        return _login_page(request, area, "The form expired; please try again.", 403, next_url)
    row = lookup_key(request.app.state.registry, api_key.strip()) if api_key else None
    if row is None:
        # a re-displayed form, not an API answer: 200 keeps the browser console clean
        return _login_page(request, area, "That API key is not valid.", 200, next_url)
    if area == "admin" and not row.is_admin:
        return _login_page(request, area, "That key is not an admin key. Tenants sign in at /app.", 200, next_url)
    resp = RedirectResponse(_safe_next(next_url, area), status_code=303)
    issue_session(resp, row, request.app.state.settings)
    resp.delete_cookie(LOGIN_CSRF_COOKIE, path="/")
    return resp


def _logout(request: Request, area: str, csrf_token: str) -> Response:
    ps = page_session(request)
    if ps is not None and not csrf_matches(csrf_token, ps.csrf):
        raise Problem("csrf-failed", "the log-out form's CSRF token is wrong")
    resp = RedirectResponse(f"/{area}/login", status_code=303)
    end_session(request, resp)  # revoked on the server: a copy of the cookie stops working too
    return resp


@router.get("/admin/login", response_class=HTMLResponse)
def admin_login_form(request: Request) -> Response:
    ps = page_session(request)
    if ps is not None and ps.principal.is_admin:
        return RedirectResponse(_safe_next(request.query_params.get("next"), "admin"), status_code=303)
    return _login_page(request, "admin")


@router.post("/admin/login")
def admin_login(request: Request, api_key: str = Form(""), csrf_token: str = Form(""),
                next: str = Form("/admin")) -> Response:
    return _login(request, "admin", api_key, csrf_token, next)


@router.post("/admin/logout")
def admin_logout(request: Request, csrf_token: str = Form("")) -> Response:
    return _logout(request, "admin", csrf_token)


@router.get("/app/login", response_class=HTMLResponse)
def app_login_form(request: Request) -> Response:
    if page_session(request) is not None:
        return RedirectResponse(_safe_next(request.query_params.get("next"), "app"), status_code=303)
    return _login_page(request, "app")


@router.post("/app/login")
def app_login(request: Request, api_key: str = Form(""), csrf_token: str = Form(""),
              next: str = Form("/app")) -> Response:
    return _login(request, "app", api_key, csrf_token, next)


@router.post("/app/logout")
def app_logout(request: Request, csrf_token: str = Form("")) -> Response:
    return _logout(request, "app", csrf_token)


# admin pages -----------------------------------------------------------------------------------------
@router.get("/admin", response_class=HTMLResponse)
def admin_overview(request: Request, ps: PageSession = Depends(admin_page_session)) -> Response:
    registry = request.app.state.registry
    settings = request.app.state.settings
    within = max(15.0, 3 * settings.worker_heartbeat_s)
    failures = rq.recent_failures(registry, limit=15)
    return _render(request, "admin_overview.html", ps, "admin",
                   counts=rq.status_counts(registry), queues=rq.queue_lengths(registry),
                   workers=rq.live_workers(registry, within_s=within), within=within,
                   failures=[JobEnvelope.of(j) for j in failures],
                   failure_tenants={j.id: j.tenant_id for j in failures},
                   embedded_worker=_embedded_worker(request))


def _embedded_worker(request: Request) -> dict | None:
    """The supervised embedded worker's state (service/supervisor.py), None when none runs here."""
    supervisor = getattr(request.app.state, "worker_supervisor", None)
    return supervisor.status() if supervisor is not None else None


@router.get("/admin/jobs", response_class=HTMLResponse)
def admin_jobs(request: Request, status: str = "", kind: str = "", subject: str = "", tenant: str = "",
               before: str = "", ps: PageSession = Depends(admin_page_session)) -> Response:
    registry = request.app.state.registry
    filters = {"status": status if status in STATUSES else "", "kind": kind if kind in KINDS else "",
               "subject": subject.strip()[:40], "tenant": tenant.strip()[:40]}
    rows = dq.jobs(registry, filters["tenant"] or None, filters["status"] or None, filters["kind"] or None,
                   filters["subject"] or None, limit=JOBS_PAGE, before=before.strip()[:40] or None)
    older = None
    if len(rows) == JOBS_PAGE:
        older = "/admin/jobs?" + urlencode({**{k: v for k, v in filters.items() if v}, "before": rows[-1].id})
    return _render(request, "admin_jobs.html", ps, "admin", jobs=rows, filters=filters,
                   tenants=dq.tenants(registry), job_tenants=dq.job_tenants(registry, [j.id for j in rows]),
                   older=older, newest="/admin/jobs?" + urlencode({k: v for k, v in filters.items() if v})
                   if before else None)


@router.get("/admin/jobs/{job_id}", response_class=HTMLResponse)
def admin_job(request: Request, job_id: str, ps: PageSession = Depends(admin_page_session)) -> Response:
    page = dq.job_page(request.app.state.registry, job_id, None)
    if page is None:
        return _not_found(request, ps, "admin", f"job {job_id}")
    return _render(request, "job.html", ps, "admin", page=page, job=page.job)


@router.get("/admin/subjects", response_class=HTMLResponse)
def admin_subjects(request: Request, tenant: str = "", ps: PageSession = Depends(admin_page_session)) -> Response:
    registry = request.app.state.registry
    tenant = tenant.strip()[:40]
    return _render(request, "admin_subjects.html", ps, "admin", rows=dq.subjects(registry, tenant or None),
                   tenants=dq.tenants(registry), tenant=tenant)


@router.get("/admin/subjects/{subject_id}", response_class=HTMLResponse)
def admin_subject(request: Request, subject_id: str,
                  ps: PageSession = Depends(admin_page_session)) -> Response:
    page = dq.subject_page(request.app.state.registry, subject_id, None)
    if page is None:
        return _not_found(request, ps, "admin", f"subject {subject_id}")
    return _render(request, "subject.html", ps, "admin", page=page, subject=page.subject,
                   job_tenants=dq.job_tenants(request.app.state.registry, [j.id for j in page.jobs]))


@router.get("/admin/upload", response_class=HTMLResponse)
def admin_upload(request: Request, ps: PageSession = Depends(admin_page_session)) -> Response:
    return _render(request, "admin_upload.html", ps, "admin")


@router.post("/admin/api/jobs/{job_id}/retry", status_code=202)
def admin_retry(job_id: str, request: Request, principal: Principal = Depends(require_admin)) -> Any:
    """Retry a failed or canceled job as a new job (admin; with a cookie session it needs X-CSRF-Token)."""
    registry = request.app.state.registry

    job = rq.retry_job(registry, job_id)
    enqueue(request.app.state.celery, job, registry)
    with registry.session() as s:
        return render_job(s, job)


@router.get("/dashboard-api/jobs")
def jobs_batch(request: Request, ids: str = "", principal: Principal = Depends(require("read"))) -> dict:
    """Envelopes of several jobs in one request (the pages poll their live progress bars with it).
    Other tenants' ids are left out, unless the caller is an admin."""
    wanted = [i for i in dict.fromkeys(x.strip() for x in ids.split(",")) if i][:200]
    items = dq.jobs_by_id(request.app.state.registry, wanted,
                          None if principal.is_admin else principal.tenant_id)
    return {"items": [j.model_dump(mode="json") for j in items]}


# the tenant's page -----------------------------------------------------------------------------------
@router.get("/app", response_class=HTMLResponse)
def app_home(request: Request, ps: PageSession = Depends(app_page_session)) -> Response:
    registry = request.app.state.registry
    tid = ps.principal.tenant_id
    return _render(request, "app_home.html", ps, "app", rows=dq.subjects(registry, tid),
                   jobs=dq.jobs(registry, tid, limit=50))


@router.get("/app/subjects/{subject_id}", response_class=HTMLResponse)
def app_subject(request: Request, subject_id: str, ps: PageSession = Depends(app_page_session)) -> Response:
    page = dq.subject_page(request.app.state.registry, subject_id, ps.principal.tenant_id)
    if page is None:
        return _not_found(request, ps, "app", f"subject {subject_id}")
    return _render(request, "subject.html", ps, "app", page=page, subject=page.subject)


@router.get("/app/jobs/{job_id}", response_class=HTMLResponse)
def app_job(request: Request, job_id: str, ps: PageSession = Depends(app_page_session)) -> Response:
    page = dq.job_page(request.app.state.registry, job_id, ps.principal.tenant_id)
    if page is None:
        return _not_found(request, ps, "app", f"job {job_id}")
    return _render(request, "job.html", ps, "app", page=page, job=page.job)


from service.dashboard.viewer import router as _viewer_router  # noqa: E402 - the 3D pages (viewer.py)

router.include_router(_viewer_router)
