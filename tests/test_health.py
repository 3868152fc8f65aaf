from __future__ import annotations

from fastapi.testclient import TestClient

from service.app import create_app


def test_health_answers(settings_env) -> None:
    client = TestClient(create_app())
    r = client.get("/v1/health")
    assert r.status_code == 200 and r.json()["status"] in ("ok", "degraded")
