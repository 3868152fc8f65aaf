"""Admin dashboard (``/admin``) and the tenant's page (``/app``); see docs/dashboard.md."""

from service.dashboard.router import router

__all__ = ["router"]
