"""``/v1/health``: liveness with the state of the database, the broker and the workers;
``/v1/health/ready``: 503 unless all three are fine and the database and the artifact store can be
written (a write probe of each; ``failed`` names what is not fine)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Depends, Request
from fastapi.responses import JSONResponse
from sqlalchemy import text

import psfa
from service.deps import get_celery, get_registry, get_settings, get_storage
from service.problems import UNAVAILABLE_RETRY_AFTER_S
from service.registry import queries
from service.registry.db import outage_reason
from worker import warm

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
        checks["broker"] = {"ok": True, "transport": conn.transport.driver_type}  # filesystem, redis, ...
    except Exception as e:  # noqa: BLE001
        checks["broker"] = {"ok": False, "error": type(e).__name__}
    try:
        workers = queries.live_workers(registry, within_s=max(15.0, 3 * settings.worker_heartbeat_s))
        models = {w.hostname: warm.summary(w.state) for w in workers}
        checks["workers"] = {"ok": bool(workers), "live": len(workers),
                             "queues": sorted({q for w in workers for q in (w.queues or [])}),
                             "warm": sum(m == "warm" for m in models.values()), "models": models}
    except Exception as e:  # noqa: BLE001
        checks["workers"] = {"ok": False, "error": type(e).__name__}
    return checks


@router.get("", operation_id="getHealth")
def health(request: Request, registry=Depends(get_registry), celery=Depends(get_celery),
           settings=Depends(get_settings)) -> dict:
    """Liveness: always 200 while the process serves; ``status`` is ``ok`` or ``degraded``.
    ``embedded_worker``: the supervised worker of ``python -m service`` (``state``, ``pid``,
    ``restarts``, ``last_exit_code``, ...), null when this process runs none. ``checks.workers.models``:
    per live worker ``warm`` (its models loaded at start), ``warming`` or ``cold``. ``fast_path``: this
    API process's runner of short animations (``enabled``, ``warm``, ``slots``, ``busy``), or null."""
    checks = _checks(registry, celery, settings)
    ok = all(c["ok"] for c in checks.values())
    fast = getattr(request.app.state, "fast_animate", None)
    return {"status": "ok" if ok else "degraded", "version": psfa.__version__, "checks": checks,
            "embedded_worker": _embedded_worker(request), "fast_path": fast.status() if fast is not None else None}


def _embedded_worker(request: Request) -> dict | None:
    """The state of the worker this process supervises (service/supervisor.py), or None."""
    supervisor = getattr(request.app.state, "worker_supervisor", None)
    return supervisor.status() if supervisor is not None else None


def _database_writable(registry) -> dict:
    """Write probe of the registry (a no-op UPDATE in a rolled-back transaction, 2 s lock wait at most)."""
    try:
        registry.probe_write()
    except Exception as e:  # noqa: BLE001 - any failure means "not ready"
        return {"ok": False, "error": type(e).__name__, "reason": outage_reason(e)}
    return {"ok": True, "writable": True}


def _storage_writable(storage) -> dict:
    """Write probe of the artifact store: a tiny object written and deleted."""
    try:
        storage.probe_write()
    except Exception as e:  # noqa: BLE001 - any failure means "not ready"
        return {"ok": False, "error": type(e).__name__, "reason": str(e)[:300]}
    return {"ok": True, "writable": True}


@router.get("/ready", operation_id="getReadiness", responses={503: {"description": "Not ready"}})
def ready(registry=Depends(get_registry), celery=Depends(get_celery), settings=Depends(get_settings),
          storage=Depends(get_storage)) -> JSONResponse:
    """Readiness: 200 when the database and the artifact store can be written, the broker answers and at
    least one worker heartbeat is fresh; else 503 with `failed` naming the checks that are not fine."""
    checks = _checks(registry, celery, settings)
    if checks["database"]["ok"]:
        checks["database"] = _database_writable(registry)
    checks["storage"] = _storage_writable(storage)
    failed = [name for name, c in checks.items() if not c["ok"]]
    headers = {"Retry-After": str(UNAVAILABLE_RETRY_AFTER_S)} if failed else None
    return JSONResponse({"ready": not failed, "failed": failed, "checks": checks},
                        status_code=503 if failed else 200, headers=headers)
