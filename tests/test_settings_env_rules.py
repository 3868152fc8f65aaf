"""Only ``PSFA_ENV=development`` accepts the development secret and the bootstrap keys (issue 16, item 7)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from pydantic import ValidationError

from psfa.settings import INSECURE_DEV_SECRET, Settings

REPO = Path(__file__).resolve().parents[1]
GOOD_SECRET = "s" * 40


@pytest.mark.parametrize("env", ["test", "production"])
def test_non_development_refuses_the_development_secret(settings_env, monkeypatch, env) -> None:
    monkeypatch.setenv("PSFA_ENV", env)
    monkeypatch.setenv("PSFA_BOOTSTRAP_DEV_KEYS", "false")
    with pytest.raises(ValidationError, match=f"PSFA_ENV={env}.*PSFA_SECRET_KEY"):
        Settings()
    monkeypatch.setenv("PSFA_SECRET_KEY", INSECURE_DEV_SECRET)
    with pytest.raises(ValidationError, match="PSFA_SECRET_KEY"):
        Settings()
    monkeypatch.setenv("PSFA_SECRET_KEY", "short")
    with pytest.raises(ValidationError, match="32"):
        Settings()


@pytest.mark.parametrize("env", ["test", "production"])
def test_non_development_refuses_bootstrap_keys(settings_env, monkeypatch, env) -> None:
    monkeypatch.setenv("PSFA_ENV", env)
    monkeypatch.setenv("PSFA_SECRET_KEY", GOOD_SECRET)
    with pytest.raises(ValidationError, match=f"PSFA_ENV={env}.*PSFA_BOOTSTRAP_DEV_KEYS"):
        Settings()
    monkeypatch.setenv("PSFA_BOOTSTRAP_DEV_KEYS", "false")
    assert Settings().env.value == env


def test_explicit_settings_objects_follow_the_same_rule(settings_env) -> None:
    with pytest.raises(ValidationError, match="PSFA_SECRET_KEY"):
        Settings(env="test", bootstrap_dev_keys=False)
    assert Settings(env="test", secret_key=GOOD_SECRET, bootstrap_dev_keys=False).env.value == "test"


def test_development_still_accepts_the_defaults(settings_env) -> None:
    s = Settings()
    assert s.env.value == "development" and s.secret_key == INSECURE_DEV_SECRET and s.bootstrap_dev_keys


def test_service_start_refuses_with_a_clear_error(tmp_path) -> None:
    """``python -m service`` with PSFA_ENV=test and the development defaults exits before serving, with
    one readable line naming the setting (no traceback)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_")}
    env.update({"PSFA_ENV": "test", "PSFA_DATA_DIR": str(tmp_path)})
    r = subprocess.run([sys.executable, "-m", "service", "migrate"], cwd=REPO, env=env, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert "PSFA_SECRET_KEY" in r.stderr and "PSFA_ENV=test" in r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "psfa.db").exists()
