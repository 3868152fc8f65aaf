"""Cheap polls of ``GET /v1/jobs/{id}`` (service/poll.py): the fast path answers the same bytes as the
route, ETag / If-None-Match with 304, and every refusal (401, 403, 404) stays the route's."""

from __future__ import annotations

import datetime as dt

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import update

from service import poll
from service.app import create_app
from service.auth import Principal, create_key
from service.registry.db import Registry
from service.registry.ids import new_id
from service.registry.jobs import add_log
from service.registry.models import Job, JobLog, utcnow


def _jobs(reg) -> dict[str, str]:
    """Jobs of tenant A in every state the envelope renders differently."""
    ids = {name: new_id("job") for name in ("queued", "running", "succeeded", "failed")}
    now = utcnow()
    with reg.session() as s:
        s.add(Job(id=ids["queued"], tenant_id="ten_a", kind="animate", input={"source": "text", "text": "hé ✓"}))
        s.add(Job(id=ids["running"], tenant_id="ten_a", kind="enroll", status="running", input={"x": [1, 2.5]},
                  progress_stage="train", progress_percent=41.337, attempts=1, subject_id="sub_1", started_at=now))
        s.add(Job(id=ids["succeeded"], tenant_id="ten_a", kind="animate", status="succeeded", attempts=1,
                  input={"outputs": ["npz"]}, progress_stage="done", progress_percent=100.0, started_at=now,
                  completed_at=now + dt.timedelta(seconds=1),
                  output={"frames": 250, "fps": 25.0, "duration_s": 1e-05,
                          "artifacts": [{"id": "art_1", "format": "npz", "url": "/v1/artifacts/art_1"}]}))
        s.add(Job(id=ids["failed"], tenant_id="ten_a", kind="animate", status="failed", progress_stage="failed",
                  error={"type": "https://psfa.dev/problems/too-short", "status": 422, "detail": "short"},
                  completed_at=now))
        for i in range(25):
            s.add(JobLog(job_id=ids["running"], message=f"line {i}"))
    return ids


@pytest.fixture()
def slow_client(api):
    """A second app on the same registry without the fast path: every poll goes through the route."""
    settings = api.settings.model_copy(update={"poll_fast_path": False})
    client = TestClient(create_app(settings, migrate=False))
    yield client
    client.close()


def _get(client, job_id: str, headers: dict):
    r = client.get(f"/v1/jobs/{job_id}", headers=headers)
    return r.status_code, r.content, r.headers.get("etag"), r.headers.get("content-type")


def test_fast_path_answers_the_routes_bytes(api, slow_client) -> None:
    ids = _jobs(api.app.state.registry)
    fast_hits = []
    api.client.get(f"/v1/jobs/{ids['queued']}", headers=api.h())  # validates the key: cached from now on
    original = poll.JobReader.read

    def spy(self, *a, **kw):
        fast_hits.append(a[0])
        return original(self, *a, **kw)

    poll.JobReader.read = spy
    try:
        for name, job_id in ids.items():
            for key in (api.key_a, api.admin):
                fast = _get(api.client, job_id, api.h(key))
                slow = _get(slow_client, job_id, api.h(key))
                assert fast == slow, name
                assert fast[0] == 200 and fast[2] and fast[3] == "application/json"
    finally:
        poll.JobReader.read = original
    assert len(fast_hits) >= len(ids)  # the tenant key's polls took the fast path
    body = api.client.get(f"/v1/jobs/{ids['running']}", headers=api.h()).json()
    assert body["logs"] == [f"line {i}" for i in range(5, 25)] and body["progress"]["percent"] == 41.337


def test_if_none_match_answers_304_until_the_job_changes(api, slow_client) -> None:
    reg = api.app.state.registry
    ids = _jobs(reg)
    job_id = ids["running"]
    for client in (api.client, slow_client, api.client):  # the route first (key not cached), then both
        first = client.get(f"/v1/jobs/{job_id}", headers=api.h())
        tag = first.headers["etag"]
        for sent in (tag, f"W/{tag}", f'"other", {tag}', "*"):
            r = client.get(f"/v1/jobs/{job_id}", headers=api.h(**{"If-None-Match": sent}))
            assert r.status_code == 304 and r.content == b"" and r.headers["etag"] == tag
        r = client.get(f"/v1/jobs/{job_id}", headers=api.h(**{"If-None-Match": '"other"'}))
        assert r.status_code == 200 and r.json() == first.json()
    add_log(reg, job_id, "a new line")  # the logs changed: a new tag, 200
    r = api.client.get(f"/v1/jobs/{job_id}", headers=api.h(**{"If-None-Match": tag}))
    assert r.status_code == 200 and r.headers["etag"] != tag and r.json()["logs"][-1] == "a new line"
    tag = r.headers["etag"]
    with reg.session() as s:  # progress (the worker's renew) changes the tag too
        s.execute(update(Job).where(Job.id == job_id).values(progress_percent=50.0, updated_at=utcnow()))
    r = slow_client.get(f"/v1/jobs/{job_id}", headers=api.h(**{"If-None-Match": tag}))
    assert r.status_code == 200 and r.json()["progress"]["percent"] == 50.0
    assert api.client.get(f"/v1/jobs/{job_id}", headers=api.h()).headers["etag"] == r.headers["etag"]


def test_refusals_stay_the_routes(api, slow_client) -> None:
    reg = api.app.state.registry
    ids = _jobs(reg)
    write_only, _ = create_key(reg, "ten_a", "w", scopes=("write",))
    for client in (api.client, api.client, slow_client):  # twice: the second time the keys are cached
        cases = {
            "other tenant": client.get(f"/v1/jobs/{ids['queued']}", headers=api.h(api.key_b)),
            "missing": client.get("/v1/jobs/job_nope", headers=api.h()),
            "too long": client.get("/v1/jobs/" + "j" * 41, headers=api.h()),
            "bad key": client.get(f"/v1/jobs/{ids['queued']}", headers=api.h("psfa_wrong")),
            "no key": client.get(f"/v1/jobs/{ids['queued']}"),
            "no read scope": client.get(f"/v1/jobs/{ids['queued']}", headers=api.h(write_only)),
        }
        assert {k: r.status_code for k, r in cases.items()} == {
            "other tenant": 404, "missing": 404, "too long": 404, "bad key": 401, "no key": 401,
            "no read scope": 403}
        assert all(r.headers["content-type"] == "application/problem+json" for r in cases.values())
        assert "etag" not in cases["other tenant"].headers
    # the X-API-Key header and a lower-case scheme are read as the route reads them
    for headers in ({"X-API-Key": api.key_a}, {"Authorization": f"bearer {api.key_a}"}):
        assert api.client.get(f"/v1/jobs/{ids['queued']}", headers=headers).status_code == 200


def test_raw_reader_equals_the_core_query(api) -> None:
    reg = api.app.state.registry
    ids = _jobs(reg)
    _reader_equals_core(reg, ids)


def _reader_equals_core(reg: Registry, ids: dict[str, str]) -> None:
    reader = poll.JobReader(reg.engine)
    admin = Principal("admin", "k", ("read",), True)
    for job_id in ids.values():
        with reg.engine.connect() as conn:
            row, lines = poll.read_job(conn, job_id), poll.log_lines(conn, job_id)
        got = reader.read(job_id, admin, None)
        assert got == (row, lines, poll.etag(row))
        assert poll.envelope_json(*got[:2]) == poll.envelope_json(row, lines)
        assert row.created_at.tzinfo is not None and isinstance(row.input, dict)
    assert reader.read("job_nope", admin, None) is None
    assert reader.read(ids["queued"], Principal("ten_b", "k", ("read",), False), None) is None


def test_raw_reader_on_postgresql() -> None:
    from svc_procs import postgres_schema

    from service.auth import create_tenant

    with postgres_schema("psfa_test") as url:
        reg = Registry(url)
        reg.upgrade()
        create_tenant(reg, "A", "ten_a")
        _reader_equals_core(reg, _jobs(reg))
        reg.dispose()


def test_not_modified_reads_if_none_match_as_rfc_9110() -> None:
    tag = '"abc"'
    assert poll.not_modified('"abc"', tag) and poll.not_modified('W/"abc"', tag) and poll.not_modified(" * ", tag)
    assert poll.not_modified('"x", W/"abc"', tag)
    assert not poll.not_modified(None, tag) and not poll.not_modified("", tag) and not poll.not_modified('"abcd"', tag)
