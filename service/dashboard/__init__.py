"""Admin dashboard (``/admin``) and the tenant's page (``/app``); see docs/dashboard.md."""

from fastapi import FastAPI

from service.dashboard.router import router
from service.dashboard.session import install as install_session


def install(app: FastAPI) -> None:
    """Serve the dashboard's pages on ``app``, with their login redirects."""
    install_session(app)
    app.include_router(router)


__all__ = ["install", "router"]
