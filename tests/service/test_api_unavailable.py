"""Write outages answer 503 problem+json with ``Retry-After`` instead of a 500, and readiness probes
writes: ``storage-unavailable`` for the artifact store, ``database-unavailable`` for the registry.

Faults are real where the test user allows it. As root, ``chmod`` does not stop writes, so the
read-only cases switch means (each test says which): the artifact store's root folder is replaced by
a regular file (every write below it fails with an OS error), and the database is opened through a
``sqlite:///file:...?mode=ro&uri=true`` URL (SQLite itself refuses every write). S3 errors come from a
client that raises botocore's own exceptions, and from moto's S3 server (a missing bucket).
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from botocore.exceptions import ClientError, EndpointConnectionError
from fastapi.testclient import TestClient
from sqlalchemy import event, func, select
from sqlalchemy.exc import InternalError, OperationalError

from psfa.settings import Settings
from service.app import create_app
from service.registry.db import outage_reason, sqlite_file
from service.registry.models import Job, StyleVersion, Subject, Tenant, WorkerHeartbeat, utcnow
from service.storage import StorageUnavailable
from service.storage.local import LocalStorage
from service.storage.s3 import S3Storage

IS_ROOT = os.geteuid() == 0


def _problem(r, status: int, code: str) -> dict:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["code"] == code and body["type"] == f"https://psfa.dev/problems/{code}", body
    return body


def _unavailable(r, code: str) -> dict:
    body = _problem(r, 503, code)
    assert int(r.headers["retry-after"]) > 0
    return body


def _count(api, model, *where) -> int:
    with api.app.state.registry.session() as s:
        return s.scalar(select(func.count()).select_from(model).where(*where))


def _heartbeat(api) -> None:
    """A fresh worker heartbeat, so readiness depends only on the database, broker and storage."""
    with api.app.state.registry.session() as s:
        s.merge(WorkerHeartbeat(hostname="test-worker", pid=1, queues=["cpu", "train"], last_seen=utcnow()))


def _ready_subject(api) -> str:
    with api.app.state.registry.session() as s:
        s.add(Subject(id="sub_ok", tenant_id="ten_a", name="r", status="ready", current_style_version_id="sty_ok"))
        s.flush()
        s.add(StyleVersion(id="sty_ok", tenant_id="ten_a", subject_id="sub_ok", version=1, code=[0.0] * 8,
                           checkpoint_key="nowhere"))
    return "sub_ok"


def _upload_video(client, headers, path: Path):
    with open(path, "rb") as f:
        return client.post("/v1/subjects", headers=headers, files={"video": ("clip.mp4", f, "video/mp4")},
                           data={"name": "ann"})


def _upload_audio(client, headers, path: Path, subject_id: str):
    with open(path, "rb") as f:
        return client.post("/v1/animations", headers=headers, files={"audio": ("a.wav", f, "audio/wav")},
                           data={"subject_id": subject_id})


def _files(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()] if root.is_dir() else []


# -- readiness baseline -----------------------------------------------------------------------------------

def test_ready_when_everything_can_be_written(api) -> None:
    _heartbeat(api)
    r = api.client.get("/v1/health/ready")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["ready"] is True and body["failed"] == []
    assert body["checks"]["database"] == {"ok": True, "writable": True}
    assert body["checks"]["storage"] == {"ok": True, "writable": True}
    assert not _files(api.settings.data_dir / "artifacts" / ".probe")  # the probe object is deleted


# -- artifact store -------------------------------------------------------------------------------------

@pytest.fixture(params=["chmod", "root-is-a-file"])
def broken_storage(request, api) -> Iterator[str]:
    """Make the local artifact store unwritable: ``chmod 555`` on its root (skipped as root, where it
    has no effect) or its root folder replaced by a regular file (works for every user)."""
    root = Path(api.app.state.storage.root)
    if request.param == "chmod":
        if IS_ROOT:
            pytest.skip("running as root: chmod does not stop writes (the root-is-a-file case covers it)")
        os.chmod(root, 0o555)
    else:
        shutil.rmtree(root)
        root.write_text("not a folder\n")
    yield request.param
    if root.is_file():
        root.unlink()
        root.mkdir()
    os.chmod(root, 0o755)


def test_storage_write_failure_is_503_and_stores_nothing(api, media, broken_storage) -> None:
    _heartbeat(api)
    sub = _ready_subject(api)
    body = _unavailable(_upload_video(api.client, api.h(), media["ok_video"]), "storage-unavailable")
    assert "artifact store" in body["detail"] and str(api.settings.data_dir) not in body["detail"]
    _unavailable(_upload_audio(api.client, api.h(), media["wav"], sub), "storage-unavailable")
    assert _count(api, Subject) == 1 and _count(api, Job) == 0  # only the pre-made subject; no job
    assert not list((api.settings.data_dir / "tmp" / "uploads").glob("*"))  # spool cleaned
    assert api.client.get("/v1/subjects", headers=api.h()).status_code == 200  # reads still work

    r = api.client.get("/v1/health/ready")
    assert r.status_code == 503 and r.headers["retry-after"], r.text
    assert r.json()["failed"] == ["storage"]
    assert r.json()["checks"]["storage"]["error"] == "StorageUnavailable"
    assert r.json()["checks"]["database"]["ok"] is True


def test_storage_recovers(api, media) -> None:
    root = Path(api.app.state.storage.root)
    shutil.rmtree(root)
    root.write_text("not a folder\n")
    _unavailable(_upload_video(api.client, api.h(), media["ok_video"]), "storage-unavailable")
    root.unlink()
    root.mkdir()
    assert _upload_video(api.client, api.h(), media["ok_video"]).status_code == 201
    assert _count(api, Subject) == 1


class _FailingS3:
    """An S3 client whose every call fails the way botocore does."""

    class exceptions:  # mirrors boto3's client.exceptions
        ClientError = ClientError

    def __init__(self, error: Exception) -> None:
        self.error = error

    def __getattr__(self, name: str):
        def call(*args, **kwargs):
            raise self.error

        return call


@pytest.mark.parametrize("error,reason", [
    (ClientError({"Error": {"Code": "AccessDenied", "Message": "no"}}, "CreateMultipartUpload"), "AccessDenied"),
    (EndpointConnectionError(endpoint_url="http://127.0.0.1:1"), "EndpointConnectionError"),
])
def test_s3_client_errors_are_storage_unavailable(api, media, error, reason) -> None:
    _heartbeat(api)
    store = S3Storage("bucket", "psfa", client=_FailingS3(error))
    with pytest.raises(StorageUnavailable, match=reason):
        store.probe_write()
    with pytest.raises(StorageUnavailable):
        store.delete_prefix("tenants/x")
    api.app.state.storage = store
    body = _unavailable(_upload_video(api.client, api.h(), media["ok_video"]), "storage-unavailable")
    assert reason in body["detail"]
    assert _count(api, Subject) == 0
    r = api.client.get("/v1/health/ready")
    assert r.status_code == 503 and r.json()["failed"] == ["storage"], r.text


def test_s3_refusal_from_a_real_server_is_storage_unavailable(api, media, s3_server) -> None:
    """The same through moto's S3 server and the real boto3 client: a bucket that does not exist
    (``NoSuchBucket`` from the server) is 503 ``storage-unavailable``, with nothing stored."""
    _heartbeat(api)
    store = S3Storage("psfa-no-such-bucket", "psfa", client=s3_server.client())
    with pytest.raises(StorageUnavailable, match="NoSuchBucket"):
        store.probe_write()
    api.app.state.storage = store
    body = _unavailable(_upload_video(api.client, api.h(), media["ok_video"]), "storage-unavailable")
    assert "NoSuchBucket" in body["detail"] and _count(api, Subject) == 0
    assert api.client.get("/v1/health/ready").json()["failed"] == ["storage"]


def test_local_storage_errors_are_os_errors_too(tmp_path) -> None:
    """StorageUnavailable stays an OSError, so callers that catch OSError (the worker) are unchanged."""
    store = LocalStorage(tmp_path / "s")
    shutil.rmtree(tmp_path / "s")
    (tmp_path / "s").write_text("x")
    with pytest.raises(OSError) as info:
        store.probe_write()
    assert isinstance(info.value, StorageUnavailable)


# -- database ---------------------------------------------------------------------------------------------

@pytest.fixture(params=["chmod", "mode-ro-url"])
def readonly_app(request, api) -> Iterator[TestClient]:
    """A second app on the same data dir whose database cannot be written: the file ``chmod 444``
    (skipped as root, where it has no effect), or the file opened with ``mode=ro`` (works for every
    user). The keys were used once on the writable app, so authentication needs no write."""
    for key in (api.key_a, api.admin):
        assert api.client.get("/v1/keys", headers=api.h(key)).status_code == 200
    db = sqlite_file(api.settings.resolved_database_url)
    url = api.settings.resolved_database_url
    if request.param == "chmod":
        if IS_ROOT:
            pytest.skip("running as root: chmod does not stop writes (the mode-ro-url case covers it)")
        os.chmod(db, 0o444)
    else:
        url = f"sqlite:///file:{db}?mode=ro&uri=true"
    settings = Settings(data_dir=api.settings.data_dir, bootstrap_dev_keys=False, database_url=url,
                        enroll_min_seconds=1.0, enroll_max_seconds=8.0, animate_max_seconds=8.0, max_upload_mb=2)
    app = create_app(settings, migrate=False)
    client = TestClient(app)
    yield client
    client.close()
    app.state.registry.dispose()
    os.chmod(db, 0o644)


def test_readonly_database_is_503_and_readiness_says_so(api, media, readonly_app) -> None:
    _heartbeat(api)
    sub = _ready_subject(api)
    tenants = _count(api, Tenant)
    c = readonly_app
    assert c.get("/v1/subjects", headers=api.h()).status_code == 200  # reads still work

    r = c.get("/v1/health/ready")
    assert r.status_code == 503 and int(r.headers["retry-after"]) > 0, r.text
    assert r.json()["failed"] == ["database"]
    assert r.json()["checks"]["database"] == {"ok": False, "error": "OperationalError", "reason": "read-only"}

    body = _unavailable(c.post("/v1/tenants", json={"name": "Nope"}, headers=api.h(api.admin)),
                        "database-unavailable")
    assert body["reason"] == "read-only" and "retry later" in body["detail"]
    _unavailable(c.post("/v1/tenants/ten_b/keys", json={"name": "x"}, headers=api.h(api.admin)),
                 "database-unavailable")
    _unavailable(c.post("/v1/animations", json={"text": "hi", "subject_id": sub}, headers=api.h()),
                 "database-unavailable")
    _unavailable(_upload_video(c, api.h(), media["ok_video"]), "database-unavailable")
    _unavailable(_upload_audio(c, api.h(), media["wav"], sub), "database-unavailable")

    assert _count(api, Tenant) == tenants and _count(api, Job) == 0 and _count(api, Subject) == 1
    tenant_a = api.settings.data_dir / "artifacts" / "tenants" / "ten_a"
    assert not _files(tenant_a)  # the uploads stored before the failed commit were removed again


def test_locked_database_fails_readiness_quickly(api) -> None:
    """Another connection holds SQLite's write lock: the probe gives up after its own 2 s, not the
    30 s busy timeout of requests, and readiness recovers once the lock is released."""
    _heartbeat(api)
    holder = sqlite3.connect(sqlite_file(api.settings.resolved_database_url), isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")
    try:
        t0 = time.monotonic()
        r = api.client.get("/v1/health/ready")
        assert time.monotonic() - t0 < 10
        assert r.status_code == 503 and r.json()["failed"] == ["database"], r.text
        assert r.json()["checks"]["database"]["reason"] == "locked"
    finally:
        holder.execute("ROLLBACK")
        holder.close()
    assert api.client.get("/v1/health/ready").status_code == 200
    # the probe restored the pooled connection's busy timeout
    with api.app.state.registry.engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30000


def test_operational_error_anywhere_is_database_unavailable(api) -> None:
    """The mapping is global: a driver error on any route (here a read of the jobs table failing with a
    disk I/O error, injected at the engine) is a 503, not a 500."""
    engine = api.app.state.registry.engine

    def fail_jobs(conn, cursor, statement, parameters, context, executemany) -> None:
        if "FROM jobs" in statement:
            raise OperationalError(statement, parameters, sqlite3.OperationalError("disk I/O error"))

    event.listen(engine, "before_cursor_execute", fail_jobs)
    try:
        body = _unavailable(api.client.get("/v1/jobs", headers=api.h()), "database-unavailable")
    finally:
        event.remove(engine, "before_cursor_execute", fail_jobs)
    assert body["reason"] == "disk-io"
    assert api.client.get("/v1/jobs", headers=api.h()).status_code == 200


class _PgError(Exception):
    """Stands in for a psycopg2 error: what the mapping reads is ``pgcode``."""

    def __init__(self, message: str, pgcode: str) -> None:
        super().__init__(message)
        self.pgcode = pgcode


@pytest.mark.parametrize("pgcode,status", [("25006", 503), ("53100", 503), ("XX000", 500)])
def test_internal_errors_by_sqlstate(api, pgcode, status) -> None:
    """PostgreSQL reports a read-only standby (25006) or a full disk (53100) as InternalError or
    OperationalError by driver: outages are 503 whatever the class, a real internal error stays a 500."""
    engine = api.app.state.registry.engine
    message = {"25006": "cannot execute INSERT in a read-only transaction",
               "53100": "could not extend file: No space left on device"}.get(pgcode, "internal error")

    def fail_jobs(conn, cursor, statement, parameters, context, executemany) -> None:
        if "FROM jobs" in statement:
            raise InternalError(statement, parameters, _PgError(message, pgcode))

    event.listen(engine, "before_cursor_execute", fail_jobs)
    try:
        with TestClient(api.app, raise_server_exceptions=False) as c:
            r = c.get("/v1/jobs", headers=api.h())
    finally:
        event.remove(engine, "before_cursor_execute", fail_jobs)
    if status == 503:
        body = _unavailable(r, "database-unavailable")
        assert body["reason"] == {"25006": "read-only", "53100": "disk-full"}[pgcode]
    else:
        _problem(r, 500, "internal-error")


@pytest.fixture()
def pg_url() -> Iterator[str]:
    """A database URL on a fresh schema of the local PostgreSQL (skipped when none is reachable)."""
    from svc_procs import postgres_schema

    with postgres_schema("psfa_test") as url:
        yield url


def test_postgresql_write_probe(pg_url) -> None:
    """On PostgreSQL: the probe passes, fails on a read-only session (``default_transaction_read_only``,
    as on a hot standby) and gives up after its own 2 s when the table is locked."""
    from sqlalchemy import text

    from service.registry.db import Registry, is_outage

    reg = Registry(pg_url)
    ro = Registry(pg_url + "%20-cdefault_transaction_read_only%3Don")
    try:
        reg.upgrade()
        reg.probe_write()
        with pytest.raises(Exception) as info:
            ro.probe_write()
        assert is_outage(info.value) and outage_reason(info.value) == "read-only"
        with reg.engine.connect() as holder:
            holder.execute(text("LOCK TABLE alembic_version IN ACCESS EXCLUSIVE MODE"))
            t0 = time.monotonic()
            with pytest.raises(Exception) as info:
                reg.probe_write()
            assert time.monotonic() - t0 < 10 and is_outage(info.value)
            holder.rollback()
        reg.probe_write()
    finally:
        reg.dispose()
        ro.dispose()


@pytest.mark.parametrize("message,reason", [
    ("attempt to write a readonly database", "read-only"),
    ("database is locked", "locked"),
    ("disk I/O error", "disk-io"),
    ("database or disk is full", "disk-full"),
    ("unable to open database file", "cannot-open"),
    ('connection to server at "10.0.0.5", port 5432 failed: Connection refused', "unreachable"),
    ("cannot execute UPDATE in a read-only transaction", "read-only"),
    ("something else", "error"),
])
def test_outage_reason(message, reason) -> None:
    assert outage_reason(OperationalError("x", {}, Exception(message))) == reason


def test_sqlite_file_of_urls(tmp_path) -> None:
    assert sqlite_file(f"sqlite:///{tmp_path}/a.db") == tmp_path / "a.db"
    assert sqlite_file(f"sqlite:///file:{tmp_path}/a.db?mode=ro&uri=true") == tmp_path / "a.db"
    assert sqlite_file("sqlite:///:memory:") is None and sqlite_file("postgresql://u@h/db") is None
