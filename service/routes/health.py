"""``/v1/health``: liveness with the state of the database, the broker and the workers;
``/v1/health/ready``: 503 unless all three are fine."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse
from sqlalchemy import text

import psfa
from service.deps import get_celery, get_registry, get_settings
from service.registry import queries

log = logging.getLogger(__name__)
router = APIRouter(prefix="/v1/health", tags=["system"])


def _checks(registry, celery, settings) -> dict:
    checks: dict = {}
    try:
        with registry.session() as s:
            s.execute(text("SELECT 1"))
        checks["database"] = {"ok": True}
    except Exception as e:  # noqa: BLE001 - any failure means "not ready"
        checks["database"] = {"ok": False, "error": type(e).__name__}
    try:
        with celery.connection_for_write() as conn:
            conn.ensure_connection(max_retries=1, timeout=2)
        checks["broker"] = {"ok": True, "transport": conn.transport_cls if isinstance(conn.transport_cls, str)
                            else type(conn.transport).__name__}
    except Exception as e:  # noqa: BLE001
        checks["broker"] = {"ok": False, "error": type(e).__name__}
    try:
        workers = queries.live_workers(registry, within_s=max(15.0, 3 * settings.worker_heartbeat_s))
        checks["workers"] = {"ok": bool(workers), "live": len(workers),
                             "queues": sorted({q for w in workers for q in (w.queues or [])})}
    except Exception as e:  # noqa: BLE001
        checks["workers"] = {"ok": False, "error": type(e).__name__}
    return checks


@router.get("", operation_id="getHealth")
def health(registry=Depends(get_registry), celery=Depends(get_celery), settings=Depends(get_settings)) -> dict:
    """Liveness: always 200 while the process serves; ``status`` is ``ok`` or ``degraded``."""
    checks = _checks(registry, celery, settings)
    ok = all(c["ok"] for c in checks.values())
    return {"status": "ok" if ok else "degraded", "version": psfa.__version__, "checks": checks}


@router.get("/ready", operation_id="getReadiness", responses={503: {"description": "Not ready"}})
def ready(registry=Depends(get_registry), celery=Depends(get_celery), settings=Depends(get_settings)) -> JSONResponse:
    """Readiness: 200 when the database, the broker and at least one worker heartbeat are fine, else 503."""
    checks = _checks(registry, celery, settings)
    ok = all(c["ok"] for c in checks.values())
    return JSONResponse({"ready": ok, "checks": checks}, status_code=200 if ok else 503)
