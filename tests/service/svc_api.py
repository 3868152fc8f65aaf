"""Helpers to build an API on a fresh data dir with two tenants and an admin key."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from fastapi.testclient import TestClient

from psfa.settings import Settings
from service.app import create_app
from service.auth import create_key, create_tenant


@dataclass
class Api:
    client: TestClient
    app: object
    settings: Settings
    key_a: str
    key_b: str
    admin: str

    def h(self, key: str | None = None, **extra: str) -> dict:
        return {"Authorization": f"Bearer {key or self.key_a}", **extra}


def make_api(data_dir: Path, **overrides) -> Api:
    settings = Settings(data_dir=data_dir, bootstrap_dev_keys=False, **overrides)
    app = create_app(settings)
    reg = app.state.registry
    create_tenant(reg, "Tenant A", "ten_a")
    create_tenant(reg, "Tenant B", "ten_b")
    create_tenant(reg, "Admins", "admin")
    key_a, _ = create_key(reg, "ten_a", "a")
    key_b, _ = create_key(reg, "ten_b", "b")
    admin, _ = create_key(reg, "admin", "root", is_admin=True)
    return Api(TestClient(app), app, settings, key_a, key_b, admin)
