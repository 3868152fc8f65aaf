"""Concurrent duplicate POSTs with one ``Idempotency-Key`` against a real server (uvicorn on a loopback
socket, SQLite registry, one thread per request released together by a barrier): exactly one request
creates, the others replay its answer or get 409 ``conflict`` (key secrets are shown only once), a
different body with the same key gets 422 ``idempotency-key-reused``; never a 500, never a second row.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import uvicorn
from sqlalchemy import func, select

from service.registry.models import ApiKey, Artifact, IdempotencyRecord, Job, StyleVersion, Subject, Tenant

N = 6


@contextmanager
def _serve(app) -> Iterator[str]:
    """``app`` served by uvicorn in a thread on a free loopback port; yields its base URL."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="off"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 20
        while not server.started and time.monotonic() < deadline:
            time.sleep(0.02)
        assert server.started, "uvicorn did not start"
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(timeout=20)
        sock.close()


@pytest.fixture()
def live(api) -> Iterator[str]:
    """The ``api`` fixture's app behind a real server."""
    with _serve(api.app) as url:
        yield url


def _fire(n: int, send: Callable[[httpx.Client, int], httpx.Response]) -> list[httpx.Response]:
    """``n`` requests from ``n`` threads, each on its own connection, released at the same instant."""
    barrier = threading.Barrier(n)

    def one(i: int) -> httpx.Response:
        with httpx.Client(timeout=120) as c:
            barrier.wait()
            return send(c, i)

    with ThreadPoolExecutor(n) as pool:
        return list(pool.map(one, range(n)))


def _count(api, model, *where) -> int:
    with api.app.state.registry.session() as s:
        return s.scalar(select(func.count()).select_from(model).where(*where))


def _statuses(responses: list[httpx.Response]) -> Counter:
    return Counter(r.status_code for r in responses)


def _assert_problem(r: httpx.Response, status: int, code: str) -> dict:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json"), r.headers
    body = r.json()
    assert body["code"] == code, body
    return body


def _ready_subject(api) -> str:
    """A subject of tenant A with a registered style version (rows only)."""
    with api.app.state.registry.session() as s:
        s.add(Subject(id="sub_race", tenant_id="ten_a", name="r", status="ready", current_style_version_id="sty_race"))
        s.flush()
        s.add(StyleVersion(id="sty_race", tenant_id="ten_a", subject_id="sub_race", version=1, code=[0.0] * 8,
                           checkpoint_key="nowhere"))
    return "sub_race"


def _stored_dirs(api, *parts: str) -> list[str]:
    root = Path(api.settings.data_dir) / "artifacts" / "tenants" / "ten_a" / Path(*parts)
    return sorted(p.name for p in root.iterdir()) if root.is_dir() else []


def test_concurrent_create_tenant_creates_one(api, live) -> None:
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/tenants", json={"name": "Race Inc"},
                                      headers=api.h(api.admin, **{"Idempotency-Key": "race-tenant"})))
    assert _statuses(rs) == {201: 1, 409: N - 1}, [(r.status_code, r.text) for r in rs]
    winner = next(r for r in rs if r.status_code == 201).json()
    for r in rs:
        if r.status_code == 409:
            assert _assert_problem(r, 409, "conflict")["resource_id"] == winner["tenant"]["id"]
    assert _count(api, Tenant, Tenant.name == "Race Inc") == 1
    assert _count(api, ApiKey, ApiKey.tenant_id == winner["tenant"]["id"]) == 1
    assert _count(api, IdempotencyRecord, IdempotencyRecord.key == "race-tenant") == 1
    # the one key that exists is the one the winner was shown
    assert httpx.get(f"{live}/v1/keys", headers=api.h(winner["key"]["secret"])).status_code == 200


def test_concurrent_create_tenant_with_two_bodies(api, live) -> None:
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/tenants", json={"name": f"Body {i % 2}"},
                                      headers=api.h(api.admin, **{"Idempotency-Key": "race-bodies"})))
    assert 500 not in _statuses(rs) and _statuses(rs)[201] == 1, [(r.status_code, r.text) for r in rs]
    won = next(r for r in rs if r.status_code == 201).json()["tenant"]["name"]
    for i, r in enumerate(rs):
        if r.status_code != 201:
            _assert_problem(r, *((409, "conflict") if f"Body {i % 2}" == won else (422, "idempotency-key-reused")))
    assert _count(api, Tenant, Tenant.name.like("Body %")) == 1


def test_concurrent_create_api_key_creates_one(api, live) -> None:
    before = _count(api, ApiKey, ApiKey.tenant_id == "ten_b")
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/tenants/ten_b/keys", json={"name": "ci"},
                                      headers=api.h(api.admin, **{"Idempotency-Key": "race-key"})))
    assert _statuses(rs) == {201: 1, 409: N - 1}, [(r.status_code, r.text) for r in rs]
    winner = next(r for r in rs if r.status_code == 201).json()
    for r in rs:
        if r.status_code == 409:
            assert _assert_problem(r, 409, "conflict")["resource_id"] == winner["id"]
    assert _count(api, ApiKey, ApiKey.tenant_id == "ten_b") == before + 1


def test_concurrent_text_animation_creates_one_job(api, live) -> None:
    sub = _ready_subject(api)
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/animations", json={"text": "hello there", "subject_id": sub},
                                      headers=api.h(**{"Idempotency-Key": "race-text"})))
    assert _statuses(rs) == {202: N}, [(r.status_code, r.text) for r in rs]
    assert len({r.json()["id"] for r in rs}) == 1
    assert len({r.headers["location"] for r in rs}) == 1
    assert _count(api, Job, Job.kind == "animate") == 1


def test_concurrent_audio_animation_creates_one_job(api, live, media) -> None:
    sub = _ready_subject(api)
    data = media["wav"].read_bytes()
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/animations", data={"subject_id": sub, "outputs": "npz"},
                                      files={"audio": ("a.wav", data, "audio/wav")},
                                      headers=api.h(**{"Idempotency-Key": "race-audio"})))
    assert _statuses(rs) == {202: N}, [(r.status_code, r.text) for r in rs]
    (job_id,) = {r.json()["id"] for r in rs}
    assert _count(api, Job, Job.kind == "animate") == 1
    assert _count(api, Artifact, Artifact.kind == "upload-audio") == 1
    assert _stored_dirs(api, "jobs") == [job_id]  # the losers' uploads were removed


def test_concurrent_subject_upload_creates_one_subject(api, live, media) -> None:
    data = media["ok_video"].read_bytes()
    rs = _fire(N, lambda c, i: c.post(f"{live}/v1/subjects", data={"name": "ann"},
                                      files={"video": ("clip.mp4", data, "video/mp4")},
                                      headers=api.h(**{"Idempotency-Key": "race-subject"})))
    assert _statuses(rs) == {201: N}, [(r.status_code, r.text) for r in rs]
    (subject_id,) = {r.json()["subject"]["id"] for r in rs}
    assert len({r.json()["job"]["id"] for r in rs}) == 1
    assert {r.headers["location"] for r in rs} == {f"/v1/subjects/{subject_id}"}
    assert _count(api, Subject) == 1 and _count(api, Job, Job.kind == "enroll") == 1
    assert _count(api, Artifact, Artifact.kind == "upload-video") == 1
    assert _stored_dirs(api, "subjects") == [subject_id]


@pytest.fixture()
def pg_api(settings_env) -> Iterator:
    """The ``api`` fixture's setup on a fresh schema of the local PostgreSQL (skipped when none is
    reachable): there the unique index, not a database-wide write lock, serialises the claimants."""
    from svc_api import make_api
    from svc_procs import postgres_schema

    with postgres_schema("psfa_race") as db_url:
        a = make_api(settings_env, database_url=db_url)
        yield a
        a.client.close()
        a.app.state.registry.dispose()


def test_concurrent_create_tenant_on_postgresql(pg_api) -> None:
    with _serve(pg_api.app) as live:
        rs = _fire(N, lambda c, i: c.post(f"{live}/v1/tenants", json={"name": "Race Inc"},
                                          headers=pg_api.h(pg_api.admin, **{"Idempotency-Key": "race-pg"})))
    assert _statuses(rs) == {201: 1, 409: N - 1}, [(r.status_code, r.text) for r in rs]
    assert _count(pg_api, Tenant, Tenant.name == "Race Inc") == 1
    winner = next(r for r in rs if r.status_code == 201).json()
    assert _count(pg_api, ApiKey, ApiKey.tenant_id == winner["tenant"]["id"]) == 1
