"""Engine and session factory of the registry, plus schema migration to the latest revision."""

from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import create_engine, event, text
from sqlalchemy.engine import Engine, make_url
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from sqlalchemy.orm import Session, sessionmaker

log = logging.getLogger(__name__)

MIGRATIONS_DIR = Path(__file__).resolve().parent / "migrations"

#: a write that changes nothing: it needs the write lock and a writable database, on every backend
_PROBE_SQL = "UPDATE alembic_version SET version_num = version_num WHERE 1 = 0"

#: words of a driver's OperationalError -> the reason shown in problems and readiness (never the raw text,
#: which may name hosts or paths)
_OUTAGE_REASONS = (("readonly", "read-only"), ("read-only", "read-only"), ("locked", "locked"),
                   ("disk i/o", "disk-io"), ("full", "disk-full"), ("no space", "disk-full"),
                   ("unable to open", "cannot-open"), ("connect", "unreachable"), ("timeout", "timeout"))


#: SQLSTATE prefixes of errors that mean "the database cannot be used now" rather than a bad statement:
#: connection (08), read-only transaction (25006, a hot standby), insufficient resources such as a full
#: disk (53), operator intervention such as a shutdown (57P)
_OUTAGE_SQLSTATES = ("08", "25006", "53", "57P")


def is_outage(exc: BaseException) -> bool:
    """True for a database error to retry later (503), False for one that is a bug (500): every
    OperationalError and pool timeout, and driver errors whose SQLSTATE is in :data:`_OUTAGE_SQLSTATES`."""
    if isinstance(exc, (OperationalError, PoolTimeout)):
        return True
    orig = getattr(exc, "orig", None)
    code = getattr(orig, "pgcode", None) or getattr(orig, "sqlstate", None)
    return isinstance(code, str) and code.startswith(_OUTAGE_SQLSTATES)


def outage_reason(exc: BaseException) -> str:
    """A short, stable reason for a database error: ``read-only``, ``locked``, ``disk-io``, ``disk-full``,
    ``cannot-open``, ``unreachable``, ``timeout`` or ``error``."""
    message = str(getattr(exc, "orig", None) or exc).lower()
    return next((reason for word, reason in _OUTAGE_REASONS if word in message), "error")


def sqlite_file(url: str) -> Path | None:
    """The database file of a SQLite URL (also ``sqlite:///file:/path?mode=ro&uri=true``), None for
    ``:memory:`` and other backends."""
    parsed = make_url(url)
    if not parsed.drivername.startswith("sqlite") or not parsed.database or parsed.database == ":memory:":
        return None
    database = parsed.database
    if database.startswith("file:"):
        database = database[len("file:"):].split("?", 1)[0]
    return Path(database)


def normalise_url(url: str) -> str:
    """``postgresql://`` means psycopg 3 to SQLAlchemy 2.1; the pinned driver is psycopg2."""
    if url.startswith(("postgresql://", "postgres://")):
        try:
            import psycopg  # noqa: F401
        except ImportError:
            return "postgresql+psycopg2://" + url.split("://", 1)[1]
    return url


def make_engine(url: str) -> Engine:
    """An engine for ``url``. SQLite gets WAL, a busy timeout and enforced foreign keys, so the API
    and worker processes can share one file."""
    url = normalise_url(url)
    if url.startswith("sqlite"):
        path = sqlite_file(url)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30})

        @event.listens_for(engine, "connect")
        def _pragmas(dbapi_conn, _record) -> None:  # pragma: no cover - exercised by every test
            cur = dbapi_conn.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=10, max_overflow=20)


class Registry:
    """Holds the engine and session factory; one per process, created from Settings."""

    def __init__(self, url: str) -> None:
        self.url = normalise_url(url)
        self.engine = make_engine(url)
        self.sessions = sessionmaker(self.engine, expire_on_commit=False)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session committed on success and rolled back on error."""
        with self.sessions() as s:
            try:
                yield s
                s.commit()
            except BaseException:
                s.rollback()
                raise

    def probe_write(self, timeout_s: float = 2.0) -> None:
        """Run a write that changes nothing in a rolled-back transaction, waiting at most ``timeout_s`` for
        the write lock; raises the driver's error (see :func:`is_outage`) when the database is read-only,
        locked or unreachable."""
        with self.engine.connect() as conn:
            if self.engine.dialect.name == "sqlite":
                before = conn.exec_driver_sql("PRAGMA busy_timeout").scalar_one()
                conn.exec_driver_sql(f"PRAGMA busy_timeout = {int(timeout_s * 1000)}")
                try:
                    conn.execute(text(_PROBE_SQL))
                finally:
                    conn.rollback()
                    conn.exec_driver_sql(f"PRAGMA busy_timeout = {int(before)}")
                return
            if self.engine.dialect.name == "postgresql":
                conn.execute(text(f"SET LOCAL lock_timeout = {int(timeout_s * 1000)}"))
                conn.execute(text(f"SET LOCAL statement_timeout = {int(timeout_s * 1000)}"))
            try:
                conn.execute(text(_PROBE_SQL))
            finally:
                conn.rollback()

    def upgrade(self) -> None:
        """Apply the Alembic migrations up to ``head`` (idempotent)."""
        from alembic import command
        from alembic.config import Config

        logging.getLogger("alembic").setLevel(max(logging.WARNING, logging.getLogger("alembic").level))
        cfg = Config()
        cfg.set_main_option("script_location", str(MIGRATIONS_DIR))
        cfg.attributes["connection_url"] = self.url
        with self.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "head")

    def dispose(self) -> None:
        self.engine.dispose()
