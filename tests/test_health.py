from __future__ import annotations

from fastapi.testclient import TestClient

from service.app import create_app


def test_health_answers(settings_env) -> None:
    client = TestClient(create_app())
    r = client.get("/v1/health")
    assert r.status_code == 200 and r.json()["status"] in ("ok", "degraded")
    checks = r.json()["checks"]
    assert checks["database"]["ok"] and checks["broker"]["ok"]
    # no worker runs in this test: liveness stays 200, readiness says 503
    assert checks["workers"] == {"ok": False, "live": 0, "queues": [], "warm": 0, "models": {}}
    ready = client.get("/v1/health/ready")
    assert ready.status_code == 503 and ready.json()["ready"] is False
