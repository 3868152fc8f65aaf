"""The Alembic migrations build exactly the models' schema, on SQLite and on PostgreSQL."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import text

from service.registry.db import MIGRATIONS_DIR, Registry
from service.registry.models import Base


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
    from svc_procs import postgres_schema

    with postgres_schema("psfa_test") as url:
        reg = Registry(url)
        reg.upgrade()
        assert _diff(reg) == []
        with reg.session() as s:
            assert s.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()
        reg.dispose()
