"""Bad inputs get the right 4xx problem+json, never a 500; idempotency replays."""

from __future__ import annotations

import pytest
from sqlalchemy import select

from service.registry.models import Artifact, Job, StyleVersion, Subject


def _problem(r, status: int, code: str) -> dict:
    assert r.status_code == status, (r.status_code, r.text)
    assert r.headers["content-type"].startswith("application/problem+json")
    body = r.json()
    assert body["code"] == code and body["type"] == f"https://psfa.dev/problems/{code}", body
    return body


def _upload(api, path, key=None, name="ann", **fields):
    with open(path, "rb") as f:
        return api.client.post("/v1/subjects", headers=api.h(key, **fields.pop("headers", {})),
                               files={"video": ("clip.mp4", f, "video/mp4")}, data={"name": name, **fields})


def test_good_upload_creates_subject_and_queued_job(api, media) -> None:
    r = _upload(api, media["ok_video"], preset="tiny")
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["subject"]["status"] == "enrolling" and body["job"]["kind"] == "enroll"
    assert body["job"]["status"] == "queued" and body["job"]["progress"] == {"stage": "queued", "percent": 0.0}
    assert body["job"]["input"]["media"]["has_audio"] is True
    with api.app.state.registry.session() as s:
        art = s.scalar(select(Artifact).where(Artifact.subject_id == body["subject"]["id"]))
        assert "clip" not in art.storage_key  # the user's file name is never used as a key
    assert api.client.get(f"/v1/subjects/{body['subject']['id']}", headers=api.h()).status_code == 200


@pytest.mark.parametrize("case,status,code", [
    ("text", 415, "not-a-video"),
    ("corrupt_video", 422, "corrupt-media"),
    ("silent_video", 422, "no-audio"),
    ("short_video", 422, "too-short"),
    ("long_video", 422, "too-long"),
    ("big", 413, "payload-too-large"),
])
def test_bad_videos(api, media, case, status, code) -> None:
    _problem(_upload(api, media[case]), status, code)
    with api.app.state.registry.session() as s:
        assert s.scalar(select(Subject.id)) is None  # nothing registered for refused uploads
    assert not list((api.settings.data_dir / "tmp" / "uploads").glob("*"))  # spool cleaned


def test_no_file_and_missing_name(api, media) -> None:
    _problem(api.client.post("/v1/subjects", headers=api.h(), data={"name": "x"}), 422, "missing-file")
    with open(media["ok_video"], "rb") as f:
        r = api.client.post("/v1/subjects", headers=api.h(), files={"video": ("a.mp4", f)})
    _problem(r, 422, "validation-error")
    _problem(_upload(api, media["ok_video"], preset="enormous"), 422, "validation-error")


def test_idempotency_key_replays_and_refuses_other_body(api, media) -> None:
    r1 = _upload(api, media["ok_video"], headers={"Idempotency-Key": "k1"})
    r2 = _upload(api, media["ok_video"], headers={"Idempotency-Key": "k1"})
    assert r1.status_code == r2.status_code == 201
    assert r1.json()["job"]["id"] == r2.json()["job"]["id"]
    assert r1.json()["subject"]["id"] == r2.json()["subject"]["id"]
    _problem(_upload(api, media["ok_video"], name="other", headers={"Idempotency-Key": "k1"}), 422,
             "idempotency-key-reused")
    # keys are per tenant: tenant B may use the same key string
    assert _upload(api, media["ok_video"], key=api.key_b, headers={"Idempotency-Key": "k1"}).status_code == 201
    with api.app.state.registry.session() as s:
        assert len(list(s.scalars(select(Job)))) == 2


def _ready_subject(api, tenant="ten_a") -> tuple[str, str]:
    """A subject with a registered style version (rows only; the worker is not involved)."""
    reg = api.app.state.registry
    with reg.session() as s:
        s.add(Subject(id=f"sub_ready_{tenant}", tenant_id=tenant, name="r", status="ready",
                      current_style_version_id=f"sty_ready_{tenant}"))
        s.flush()
        s.add(StyleVersion(id=f"sty_ready_{tenant}", tenant_id=tenant, subject_id=f"sub_ready_{tenant}", version=1,
                           code=[0.0] * 8, checkpoint_key="nowhere"))
    return f"sub_ready_{tenant}", f"sty_ready_{tenant}"


def test_animation_inputs(api, media) -> None:
    sub_a, sty_a = _ready_subject(api)
    sub_b, _ = _ready_subject(api, "ten_b")
    c = api.client
    _problem(c.post("/v1/animations", content=b"{not json", headers=api.h(**{"Content-Type": "application/json"})),
             400, "malformed-json")
    _problem(c.post("/v1/animations", headers=api.h(), json={"text": "hi"}), 422, "validation-error")
    _problem(c.post("/v1/animations", headers=api.h(), json={"text": "hi", "subject_id": "sub_nope"}), 404,
             "not-found")
    # another tenant's subject looks exactly like a missing one
    _problem(c.post("/v1/animations", headers=api.h(), json={"text": "hi", "subject_id": sub_b}), 404, "not-found")
    _problem(c.post("/v1/animations", headers=api.h(), json={"text": "hi", "subject_id": sub_a,
                                                             "outputs": ["gif"]}), 422, "validation-error")
    _problem(c.post("/v1/animations", headers=api.h(), json={"text": "hi", "subject_id": sub_a,
                                                             "models": "both"}), 422, "validation-error")
    _problem(c.post("/v1/animations", content=b"text", headers=api.h(**{"Content-Type": "text/plain"})), 415,
             "unsupported-media-type")
    _problem(c.post("/v1/animations", headers=api.h(), data={"subject_id": sub_a}), 422, "missing-file")
    with open(media["text"], "rb") as f:
        _problem(c.post("/v1/animations", headers=api.h(), data={"subject_id": sub_a},
                        files={"audio": ("a.wav", f)}), 415, "not-audio")
    with open(media["long_wav"], "rb") as f:
        _problem(c.post("/v1/animations", headers=api.h(), data={"subject_id": sub_a},
                        files={"audio": ("a.wav", f)}), 422, "too-long")
    with open(media["wav"], "rb") as f:
        r = c.post("/v1/animations", headers=api.h(**{"Idempotency-Key": "a1"}),
                   data={"subject_id": sub_a, "outputs": "npz,mp4"}, files={"audio": ("a.wav", f)})
    assert r.status_code == 202, r.text
    job = r.json()
    assert job["kind"] == "animate" and job["input"]["outputs"] == ["npz", "mp4"]
    assert job["input"]["style_version_id"] == sty_a
    with open(media["wav"], "rb") as f:
        again = c.post("/v1/animations", headers=api.h(**{"Idempotency-Key": "a1"}),
                       data={"subject_id": sub_a, "outputs": "npz,mp4"}, files={"audio": ("a.wav", f)})
    assert again.json()["id"] == job["id"]
    t1 = c.post("/v1/animations", headers=api.h(**{"Idempotency-Key": "t1"}), json={"text": "hi", "subject_id": sub_a})
    t2 = c.post("/v1/animations", headers=api.h(**{"Idempotency-Key": "t1"}), json={"text": "hi", "subject_id": sub_a})
    assert t1.status_code == t2.status_code == 202 and t1.json()["id"] == t2.json()["id"]
    _problem(c.post("/v1/animations", headers=api.h(**{"Idempotency-Key": "t1"}),
                    json={"text": "bye", "subject_id": sub_a}), 422, "idempotency-key-reused")


def test_jobs_are_tenant_scoped_and_paginated(api, media) -> None:
    sub_a, _ = _ready_subject(api)
    ids = [api.client.post("/v1/animations", headers=api.h(), json={"text": f"n {i}", "subject_id": sub_a}).json()["id"]
           for i in range(5)]
    page1 = api.client.get("/v1/jobs?limit=2", headers=api.h()).json()
    page2 = api.client.get(f"/v1/jobs?limit=2&cursor={page1['next_cursor']}", headers=api.h()).json()
    page3 = api.client.get(f"/v1/jobs?limit=2&cursor={page2['next_cursor']}", headers=api.h()).json()
    seen = [j["id"] for p in (page1, page2, page3) for j in p["items"]]
    assert seen == sorted(ids, reverse=True) and page3["next_cursor"] is None
    assert api.client.get("/v1/jobs", headers=api.h(api.key_b)).json()["items"] == []
    _problem(api.client.get(f"/v1/jobs/{ids[0]}", headers=api.h(api.key_b)), 404, "not-found")
    assert len(api.client.get("/v1/jobs", headers=api.h(api.admin)).json()["items"]) == 5
    assert api.client.get("/v1/jobs?status=queued&kind=animate", headers=api.h()).json()["items"]
    _problem(api.client.get("/v1/jobs?status=bogus", headers=api.h()), 422, "validation-error")


def test_cancel_queued_job_and_logs(api) -> None:
    sub_a, _ = _ready_subject(api)
    job = api.client.post("/v1/animations", headers=api.h(), json={"text": "x", "subject_id": sub_a}).json()
    r = api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.h())
    assert r.status_code == 202 and r.json()["status"] == "canceled"
    assert api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.h()).json()["status"] == "canceled"
    logs = api.client.get(f"/v1/jobs/{job['id']}/logs", headers=api.h()).json()
    assert any("canceled" in e["message"] for e in logs["items"])
    _problem(api.client.post(f"/v1/jobs/{job['id']}/cancel", headers=api.h(api.key_b)), 404, "not-found")



def test_retry_failed_job(api) -> None:
    sub_a, sty_a = _ready_subject(api)
    with api.app.state.registry.session() as s:
        for jid, status in (("job_fail_a", "failed"), ("job_done_a", "succeeded"), ("job_wait_a", "queued")):
            s.add(Job(id=jid, tenant_id="ten_a", kind="animate", subject_id=sub_a, style_version_id=sty_a,
                      status=status, queue="cpu", input={"text": "x", "subject_id": sub_a},
                      error={"code": "tts-failed", "detail": "no voice"} if status == "failed" else None))
    r = api.client.post("/v1/jobs/job_fail_a/retry", headers=api.h())
    assert r.status_code == 202, r.text
    new = r.json()
    assert new["id"] != "job_fail_a" and new["status"] == "queued" and new["kind"] == "animate"
    assert new["input"] == {"text": "x", "subject_id": sub_a, "retry_of": "job_fail_a"}
    old = api.client.get("/v1/jobs/job_fail_a", headers=api.h()).json()
    assert old["status"] == "failed" and old["error"]["code"] == "tts-failed" and "retry_of" not in old["input"]
    _problem(api.client.post("/v1/jobs/job_fail_a/retry", headers=api.h()), 409, "conflict")  # retry pending
    for jid in ("job_done_a", "job_wait_a"):
        _problem(api.client.post(f"/v1/jobs/{jid}/retry", headers=api.h()), 409, "conflict")
    # another tenant's job looks exactly like a missing one, and nothing is created for it
    other = _problem(api.client.post("/v1/jobs/job_fail_a/retry", headers=api.h(api.key_b)), 404, "not-found")
    missing = _problem(api.client.post("/v1/jobs/job_nope/retry", headers=api.h(api.key_b)), 404, "not-found")
    assert other["detail"].replace("job_fail_a", "") == missing["detail"].replace("job_nope", "")
    # admin keys reach any tenant's job (here: its retry is still pending)
    _problem(api.client.post("/v1/jobs/job_fail_a/retry", headers=api.h(api.admin)), 409, "conflict")
    with api.app.state.registry.session() as s:
        assert [j.id for j in s.scalars(select(Job)) if (j.input or {}).get("retry_of") == "job_fail_a"] == [new["id"]]


def test_delete_subject_removes_artifacts(api, media) -> None:
    sid = _upload(api, media["ok_video"]).json()["subject"]["id"]
    folder = api.settings.data_dir / "artifacts" / "tenants" / "ten_a" / "subjects" / sid
    assert any(folder.rglob("*.mp4"))
    _problem(api.client.delete(f"/v1/subjects/{sid}", headers=api.h(api.key_b)), 404, "not-found")
    assert api.client.delete(f"/v1/subjects/{sid}", headers=api.h()).status_code == 204
    assert not folder.exists()
    _problem(api.client.get(f"/v1/subjects/{sid}", headers=api.h()), 404, "not-found")
    with api.app.state.registry.session() as s:
        assert s.scalar(select(Artifact.id).where(Artifact.subject_id == sid)) is None
        assert s.scalar(select(Job.status).where(Job.subject_id == sid)) == "canceled"


def test_artifact_download_with_ranges(api, media) -> None:
    sid = _upload(api, media["ok_video"]).json()["subject"]["id"]
    with api.app.state.registry.session() as s:
        art = s.scalar(select(Artifact).where(Artifact.subject_id == sid))
    data = media["ok_video"].read_bytes()
    full = api.client.get(f"/v1/artifacts/{art.id}", headers=api.h())
    assert full.status_code == 200 and full.content == data and full.headers["accept-ranges"] == "bytes"
    part = api.client.get(f"/v1/artifacts/{art.id}", headers=api.h(Range="bytes=10-19"))
    assert part.status_code == 206 and part.content == data[10:20]
    assert part.headers["content-range"] == f"bytes 10-19/{len(data)}"
    tail = api.client.get(f"/v1/artifacts/{art.id}", headers=api.h(Range="bytes=-5"))
    assert tail.content == data[-5:]
    _problem(api.client.get(f"/v1/artifacts/{art.id}", headers=api.h(Range=f"bytes={len(data)}-")), 416,
             "range-not-satisfiable")
    _problem(api.client.get(f"/v1/artifacts/{art.id}", headers=api.h(api.key_b)), 404, "not-found")
    _problem(api.client.get(f"/v1/artifacts/{art.id}"), 401, "unauthorized")
