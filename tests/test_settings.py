from __future__ import annotations

import pytest
from pydantic import ValidationError

from psfa.settings import Settings


def test_defaults_are_embedded(settings_env) -> None:
    s = Settings()
    assert s.port == 8000
    assert s.resolved_database_url == f"sqlite:///{settings_env / 'psfa.db'}"
    assert s.uses_embedded_broker
    assert s.resolved_storage_url == f"file://{settings_env / 'artifacts'}"


def test_parse_from_environment(settings_env, monkeypatch) -> None:
    monkeypatch.setenv("PSFA_PORT", "9123")
    monkeypatch.setenv("PSFA_BROKER_URL", "redis://127.0.0.1:6379/3")
    monkeypatch.setenv("PSFA_DATABASE_URL", "postgresql://localhost/test")
    monkeypatch.setenv("PSFA_MAX_UPLOAD_MB", "7")
    s = Settings()
    assert s.port == 9123 and not s.uses_embedded_broker
    assert s.resolved_database_url == "postgresql://localhost/test"
    assert s.max_upload_bytes == 7 * 1024 * 1024


def test_production_refuses_unsafe_defaults(settings_env, monkeypatch) -> None:
    monkeypatch.setenv("PSFA_ENV", "production")
    with pytest.raises(ValidationError, match="SECRET_KEY"):
        Settings()
    monkeypatch.setenv("PSFA_SECRET_KEY", "x" * 40)
    with pytest.raises(ValidationError, match="BOOTSTRAP_DEV_KEYS"):
        Settings()
    monkeypatch.setenv("PSFA_BOOTSTRAP_DEV_KEYS", "false")
    assert Settings().env.value == "production"


def test_bad_values_rejected(settings_env, monkeypatch) -> None:
    monkeypatch.setenv("PSFA_PORT", "70000")
    with pytest.raises(ValidationError):
        Settings()


def test_fine_tune_threads_leave_a_core_to_the_rest(monkeypatch) -> None:
    """``PSFA_TRAIN_THREADS`` 0 (the default) is every core but one, never fewer than one; any other
    value is taken as it is."""
    import os

    from psfa.settings import Settings

    monkeypatch.setattr(os, "cpu_count", lambda: 2)
    assert Settings().fine_tune_threads() == 1
    monkeypatch.setattr(os, "cpu_count", lambda: 16)
    assert Settings().fine_tune_threads() == 15
    monkeypatch.setattr(os, "cpu_count", lambda: 1)
    assert Settings().fine_tune_threads() == 1
    monkeypatch.setenv("PSFA_TRAIN_THREADS", "3")
    assert Settings().fine_tune_threads() == 3
