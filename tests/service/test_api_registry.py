"""The Alembic migrations build exactly the models' schema, on SQLite and on PostgreSQL."""

from __future__ import annotations

import uuid

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, text

from service.registry.db import MIGRATIONS_DIR, Registry
from service.registry.models import Base

PG_URL = "postgresql://postgres@127.0.0.1:5432/test"


def _head() -> str:
    """The one head revision of the migration scripts (raises if the history has branched)."""
    from alembic.script import ScriptDirectory

    return ScriptDirectory(str(MIGRATIONS_DIR)).get_current_head()


def _diff(registry: Registry) -> list:
    with registry.engine.connect() as conn:
        return compare_metadata(MigrationContext.configure(conn), Base.metadata)


def test_sqlite_migrations_match_models(tmp_path) -> None:
    reg = Registry(f"sqlite:///{tmp_path / 'r.db'}")
    reg.upgrade()
    reg.upgrade()  # idempotent
    assert _diff(reg) == []
    with reg.session() as s:  # one linear history, fully applied
        assert s.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()
    reg.dispose()


def test_postgresql_migrations_match_models() -> None:
    try:
        from service.registry.db import normalise_url

        admin = create_engine(normalise_url(PG_URL), isolation_level="AUTOCOMMIT", connect_args={"connect_timeout": 2})
        with admin.connect() as c:
            c.execute(text("SELECT 1"))
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"PostgreSQL not reachable at {PG_URL}: {type(e).__name__}")
    schema = f"psfa_test_{uuid.uuid4().hex[:8]}"
    with admin.connect() as c:
        c.execute(text(f"CREATE SCHEMA {schema}"))
    try:
        reg = Registry(f"{PG_URL}?options=-csearch_path%3D{schema}")
        reg.upgrade()
        assert _diff(reg) == []
        with reg.session() as s:
            assert s.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()
        reg.dispose()
    finally:
        with admin.connect() as c:
            c.execute(text(f"DROP SCHEMA {schema} CASCADE"))
        admin.dispose()
