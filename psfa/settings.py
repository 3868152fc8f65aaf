"""Product settings, one pydantic-settings model read from ``PSFA_*`` environment variables.

The service, the workers and the CLI all read this; the ML modules themselves take explicit configs.
"""

from __future__ import annotations

import os
from enum import Enum
from pathlib import Path
from typing import Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

#: The development secret. Refused when ``PSFA_ENV`` is not ``development``.
INSECURE_DEV_SECRET = "psfa-development-secret-do-not-use-in-production"


class Environment(str, Enum):
    development = "development"
    production = "production"
    test = "test"


def _default_data_dir() -> Path:
    return Path.home() / ".local" / "share" / "psfa"


class Settings(BaseSettings):
    """All knobs of a PSFA deployment. Env prefix ``PSFA_`` (e.g. ``PSFA_PORT=9000``)."""

    model_config = SettingsConfigDict(env_prefix="PSFA_", env_file=None, extra="ignore")

    env: Environment = Environment.development
    data_dir: Path = Field(default_factory=_default_data_dir)
    database_url: str | None = None
    """SQLAlchemy URL; default ``sqlite:///<data_dir>/psfa.db``."""
    broker_url: str | None = None
    """Celery broker; default the embedded kombu ``filesystem://`` transport under ``<data_dir>/broker``."""
    storage_url: str | None = None
    """Artifact store; default ``file://<data_dir>/artifacts``; ``s3://bucket/prefix`` for S3."""
    secret_key: str = INSECURE_DEV_SECRET
    """Signs session cookies, CSRF tokens and webhooks."""
    bootstrap_dev_keys: bool = True
    """Create an admin key and a demo tenant key on first start (development only)."""
    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=1, le=65535)
    log_level: str = "INFO"
    max_upload_mb: int = Field(default=500, ge=1)
    max_json_bytes: int = Field(default=1024 * 1024, ge=1024)
    """Largest JSON (or other non-upload) request body in bytes, counted as it arrives (413 past it)."""
    max_json_depth: int = Field(default=64, ge=2, le=1000)
    """Deepest nesting of arrays and objects accepted in a JSON body (400 ``json-too-deep`` past it)."""
    body_idle_timeout_s: float = Field(default=30.0, gt=0)
    """Longest wait for the next piece of a request body still arriving (408 ``request-timeout`` past it)."""
    body_min_rate_bytes_s: float = Field(default=1024.0, ge=0)
    """Slowest average rate of a request body, in bytes/s, once ``body_rate_grace_s`` passed (408 below
    it: a slow-loris client holds a connection for about ``body_rate_grace_s + body_idle_timeout_s`` at
    most); 0: no rate check."""
    body_rate_grace_s: float = Field(default=10.0, ge=0)
    enroll_min_seconds: float = Field(default=20.0, gt=0)
    enroll_max_seconds: float = Field(default=180.0, gt=0)
    animate_max_seconds: float = Field(default=600.0, gt=0)
    base_model_dir: Path | None = None
    """Checkpoint folder of the base model; default the one shipped inside the package."""
    companion_model_dir: Path | None = None
    """Checkpoint folder of the companion base that enroll fine-tunes beside the base model when the
    preset asks for one (``fast``: :mod:`psfa.inference.companion`); default the one shipped inside the
    package (psfa/assets/base_phonectc)."""
    aux_corpora: list[Path] = Field(default_factory=list)
    """Auxiliary corpora (folders) the enroll job replays beside the subject, instead of its small
    synthetic one (empty: the synthetic one). Real clips here scored worse than the synthetic replay
    (docs/benchmarks/quality-enroll-replay)."""

    # Service and workers (service/, worker/) -------------------------------------------------------
    session_max_age_s: int = Field(default=12 * 3600, ge=60)
    """Lifetime of the dashboard's signed session cookie."""
    auth_cache_s: float = Field(default=5.0, ge=0)
    """How long an API process trusts a validated key before asking the registry again (revocations
    made in another process take effect within this time)."""
    job_max_attempts: int = Field(default=3, ge=1)
    """A job whose worker dies this many times fails with problem type ``worker-lost``."""
    job_lease_s: float = Field(default=30.0, gt=0)
    """A running job's lease; renewed while it progresses; an expired lease means its worker is gone."""
    worker_heartbeat_s: float = Field(default=5.0, gt=0)
    """How often a worker writes its heartbeat and looks for jobs of lost workers."""
    queued_resend_s: float = Field(default=900.0, ge=0)
    """A job queued this long without change is published again (its message may be lost); 0: never."""
    worker_concurrency: int = Field(default=1, ge=1)
    task_soft_time_limit_s: int = Field(default=3 * 3600, ge=1)
    task_time_limit_s: int = Field(default=3 * 3600 + 300, ge=1)
    broker_visibility_timeout_s: int = Field(default=4 * 3600, ge=1)
    """Redis: an unacknowledged message returns to the queue after this long."""
    broker_key_prefix: str = ""
    """Redis: a prefix for every broker key, so several deployments (or test runs) share one Redis."""
    webhook_max_attempts: int = Field(default=6, ge=1)
    webhook_timeout_s: float = Field(default=10.0, gt=0)
    prefer_wait_max_s: float = Field(default=60.0, ge=0)
    """The longest ``Prefer: wait=N`` honoured."""
    embedded_worker: bool = True
    """``python -m service`` also starts one worker subprocess (both queues)."""
    inference_precision: Literal["auto", "fp32", "bf16"] = "auto"
    """The audio encoder's arithmetic when animating (``auto``: bf16 on CPUs with AMX, else fp32)."""

    # Latency (docs/api.md "Latency", docs/benchmarks/service.md) ------------------------------------
    api_workers: int = Field(default=1, ge=1, le=64)
    """API processes of ``python -m service`` (uvicorn workers sharing one port). 1 measured best on
    the 2-core project machine, where the embedded worker and the clients share the cores."""
    access_log: bool | None = None
    """uvicorn's per-request access log; None: only with ``PSFA_LOG_LEVEL=DEBUG``."""
    poll_fast_path: bool = True
    """Answer ``GET /v1/jobs/{id}`` with a recently validated key before routing (service/poll.py)."""
    fast_animate_max_s: float = Field(default=30.0, ge=0)
    """Animations of audio up to this long, with outputs among ``fast_animate_outputs``, run in the API
    process when one of its ``fast_animate_slots`` is free (0: never; the queue otherwise)."""
    fast_animate_outputs: list[str] = Field(default_factory=lambda: ["npz", "arkit"])
    fast_animate_slots: int = Field(default=1, ge=0)
    """Animations the API process runs at once on its own (the rest go to the queue)."""
    warm_models: bool = True
    """Load the base model, its featurizer and the current style versions when a worker (or the API's
    fast path) starts, so no request pays for loading them."""
    warm_styles: int = Field(default=4, ge=0)
    """How many current style versions (most recent first) are loaded at start."""
    model_cache_size: int = Field(default=12, ge=1)
    """Loaded checkpoints and featurizers kept per process (least recently used dropped); a style
    enrolled with a companion holds two checkpoints, so the default keeps the ``warm_styles`` (4) with
    both bases' featurizers."""
    inference_threads: int = Field(default=1, ge=0)
    """torch threads of an animation's network (0: torch's default). One thread measured 6-8x faster
    than two on the busy 2-core project machine (oversubscribed cores) and about as fast when quiet."""
    train_threads: int = Field(default=0, ge=0)
    """torch threads of an enrollment's fine-tune; 0: all cores but one (one thread on a 2-core host),
    so the API, animations and tracking keep a core. On the 2-core box beside one busy core, 2 threads
    took 1.62-1.65 s a step and 1 thread 0.78-0.79; quiet, 2 threads 0.61-0.73 and 1 thread 0.76-0.81
    (docs/deploy.md)."""

    def fine_tune_threads(self) -> int:
        """:attr:`train_threads`, with 0 resolved to the cores of this host but one (at least 1)."""
        return self.train_threads or max(1, (os.cpu_count() or 1) - 1)

    @model_validator(mode="after")
    def _check(self) -> Settings:
        if self.enroll_min_seconds >= self.enroll_max_seconds:
            raise ValueError("enroll_min_seconds must be below enroll_max_seconds")
        if self.env is not Environment.development:  # test and production: no development secrets
            if self.secret_key == INSECURE_DEV_SECRET or len(self.secret_key) < 32:
                raise ValueError(
                    f"PSFA_ENV={self.env.value}: PSFA_SECRET_KEY must be set to a random string of 32+ "
                    "characters (the development secret is accepted only with PSFA_ENV=development)"
                )
            if self.bootstrap_dev_keys:
                raise ValueError(f"PSFA_ENV={self.env.value}: PSFA_BOOTSTRAP_DEV_KEYS must be false "
                                 "(development keys are created only with PSFA_ENV=development)")
        return self

    # Resolved locations -------------------------------------------------------------------------
    @property
    def resolved_database_url(self) -> str:
        return self.database_url or f"sqlite:///{self.data_dir / 'psfa.db'}"

    @property
    def broker_dir(self) -> Path:
        return self.data_dir / "broker"

    @property
    def resolved_broker_url(self) -> str:
        return self.broker_url or "filesystem://"

    @property
    def uses_embedded_broker(self) -> bool:
        return self.resolved_broker_url.startswith("filesystem://")

    @property
    def resolved_storage_url(self) -> str:
        return self.storage_url or f"file://{self.data_dir / 'artifacts'}"

    @property
    def max_upload_bytes(self) -> int:
        return self.max_upload_mb * 1024 * 1024


def get_settings() -> Settings:
    """Read settings from the environment (a fresh object each call: no global state)."""
    return Settings()
