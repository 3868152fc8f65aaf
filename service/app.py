"""FastAPI application factory: everything the app needs hangs on ``app.state`` (no globals)."""

from __future__ import annotations

import logging

from fastapi import FastAPI
from starlette.types import ASGIApp, Receive, Scope, Send

import psfa
from psfa.settings import Settings, get_settings
from service import problems
from service.auth import KeyCache
from service.registry.db import Registry
from service.storage import open_storage

log = logging.getLogger(__name__)

#: multipart overhead allowed above settings.max_upload_bytes before a Content-Length is refused
_MULTIPART_SLACK = 1024 * 1024


class UploadLimit:
    """Refuse a POST whose declared Content-Length exceeds the upload limit before reading the body."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and scope["method"] in ("POST", "PUT"):
            for name, value in scope["headers"]:
                if name == b"content-length" and value.isdigit() and int(value) > self.limit + _MULTIPART_SLACK:
                    body = problems.problem_body("payload-too-large",
                                                 f"uploads are limited to {self.limit // (1024 * 1024)} MB")
                    await problems.problem_response({**body, "instance": scope["path"]})(scope, receive, send)
                    return
        await self.app(scope, receive, send)


def create_app(settings: Settings | None = None, migrate: bool = True) -> FastAPI:
    """The API app for ``settings``. ``migrate`` applies the registry migrations first."""
    settings = settings or get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    from worker.celery_app import create_celery_app

    registry = Registry(settings.resolved_database_url)
    if migrate:
        registry.upgrade()
    app = FastAPI(title="PSFA", version=psfa.__version__,
                  description="Personalized speech-driven 3D facial animation: enroll a subject from a "
                              "talking video, then animate any speech in that subject's style. "
                              "Errors are RFC 9457 problem+json with stable `type` URIs.")
    app.state.settings = settings
    app.state.registry = registry
    app.state.storage = open_storage(settings.resolved_storage_url)
    app.state.celery = create_celery_app(settings)
    app.state.key_cache = KeyCache(settings.auth_cache_s)
    problems.install(app)
    app.add_middleware(UploadLimit, limit=settings.max_upload_bytes)

    from service.routes import animations, artifacts, health, jobs, session, subjects, tenants

    for module in (health, subjects, animations, jobs, artifacts, tenants, session):
        app.include_router(module.router)
    try:
        from service.dashboard import router as dashboard_router
    except ImportError:
        log.info("no dashboard module; serving the API only")
    else:
        app.include_router(dashboard_router)

    @app.on_event("shutdown")
    def _dispose() -> None:
        registry.dispose()

    return app
