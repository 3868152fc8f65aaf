"""The 3D pages of the dashboards: a viewer that plays an animation job's GLB with its audio, and a live
page that streams a file or the microphone through ``WS /v1/stream`` (static/viewer.js, static/live.js).

three.js is the ``three`` npm package installed by ``make install`` into ``tools/node_modules`` and
served from here, no build step and no CDN: ``/dashboard-static/three/<file>`` serves a fixed list of
its ES modules, with the bare ``'three'`` import of the add-ons pointed at the served core module (the
pages' CSP forbids an inline import map).
"""

from __future__ import annotations

import functools
from pathlib import Path

from fastapi import APIRouter, Depends, Request
from fastapi.responses import FileResponse, Response

from service.dashboard import queries as dq
from service.dashboard.session import PageSession, admin_page_session, app_page_session
from service.domain.problems import Problem

HERE = Path(__file__).resolve().parent
#: where ``make install`` puts the npm packages (tools/package.json)
THREE_DIR = HERE.parents[1] / "tools" / "node_modules" / "three"
THREE_FILES = {"three.module.js": "build/three.module.js", "three.core.js": "build/three.core.js",
               "addons/controls/OrbitControls.js": "examples/jsm/controls/OrbitControls.js",
               "addons/loaders/GLTFLoader.js": "examples/jsm/loaders/GLTFLoader.js",
               "addons/utils/BufferGeometryUtils.js": "examples/jsm/utils/BufferGeometryUtils.js",
               "addons/utils/SkeletonUtils.js": "examples/jsm/utils/SkeletonUtils.js"}
PAGE_SCRIPTS = {"viewer.js", "live.js", "face3d.js"}
_JS = "text/javascript; charset=utf-8"

router = APIRouter(include_in_schema=False)


@functools.lru_cache(maxsize=len(THREE_FILES))
def _three_source(name: str, mtime: float) -> bytes:
    text = (THREE_DIR / THREE_FILES[name]).read_text(encoding="utf-8")
    return text.replace("from 'three';", "from '/dashboard-static/three/three.module.js';").encode()


@router.get("/dashboard-static/three/{name:path}")
def three_file(name: str) -> Response:
    if name not in THREE_FILES:
        raise Problem("not-found", f"no three.js file {name!r}")
    path = THREE_DIR / THREE_FILES[name]
    if not path.is_file():
        raise Problem("not-found", "three.js is not installed: run `make install` (tools/package.json)")
    return Response(_three_source(name, path.stat().st_mtime), media_type=_JS,
                    headers={"Cache-Control": "public, max-age=86400"})


@router.get("/dashboard-static/js/{name}")
def page_script(name: str) -> Response:
    if name not in PAGE_SCRIPTS:
        raise Problem("not-found", f"no static file {name!r}")
    return FileResponse(HERE / "static" / name, media_type=_JS, headers={"Cache-Control": "no-cache"})


def _viewer(request: Request, ps: PageSession, area: str, job_id: str) -> Response:
    from service.dashboard.router import _not_found, _render

    page = dq.job_page(request.app.state.registry, job_id, None if area == "admin" else ps.principal.tenant_id)
    glb = next((a for a in page.artifacts if a.kind == "glb"), None) if page is not None else None
    if page is None or glb is None:
        return _not_found(request, ps, area, f"an animation with a GLB output for job {job_id}")
    # the uploaded audio, else a text job's synthesized speech, else the MP4's sound track
    audio_id = (page.job.input or {}).get("audio_artifact_id")
    for kind in ("speech", "mp4"):
        if audio_id:
            break
        audio_id = next((a.id for a in page.artifacts if a.kind == kind), None)
    audio_url = f"/v1/artifacts/{audio_id}" if audio_id else ""
    return _render(request, "viewer.html", ps, area, job=page.job, glb_url=f"/v1/artifacts/{glb.id}",
                   audio_url=audio_url)


def _live(request: Request, ps: PageSession, area: str) -> Response:
    from service.dashboard.router import _render

    tenant = None if area == "admin" else ps.principal.tenant_id
    subjects = [r["subject"] for r in dq.subjects(request.app.state.registry, tenant)
                if r["subject"].current_style_version_id]
    return _render(request, "live.html", ps, area, subjects=subjects)


@router.get("/admin/jobs/{job_id}/viewer")
def admin_viewer(request: Request, job_id: str, ps: PageSession = Depends(admin_page_session)) -> Response:
    return _viewer(request, ps, "admin", job_id)


@router.get("/app/jobs/{job_id}/viewer")
def app_viewer(request: Request, job_id: str, ps: PageSession = Depends(app_page_session)) -> Response:
    return _viewer(request, ps, "app", job_id)


@router.get("/admin/live")
def admin_live(request: Request, ps: PageSession = Depends(admin_page_session)) -> Response:
    return _live(request, ps, "admin")


@router.get("/app/live")
def app_live(request: Request, ps: PageSession = Depends(app_page_session)) -> Response:
    return _live(request, ps, "app")
