from __future__ import annotations

from service.auth import CSRF_HEADER, SESSION_COOKIE


def test_missing_and_bad_keys_are_401_problems(api) -> None:
    for headers in ({}, {"Authorization": "Bearer psfa_wrong"}, {"X-API-Key": "nope"},
                    {"Authorization": "Basic dXNlcjpwYXNz"}):
        r = api.client.get("/v1/jobs", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["content-type"].startswith("application/problem+json")
        assert r.json()["type"] == "https://psfa.dev/problems/unauthorized"


def test_x_api_key_header_and_bearer_both_work(api) -> None:
    assert api.client.get("/v1/jobs", headers={"X-API-Key": api.key_a}).status_code == 200
    assert api.client.get("/v1/jobs", headers=api.h()).status_code == 200


def test_revoked_key_stops_working(api) -> None:
    keys = api.client.get("/v1/keys", headers=api.h()).json()
    assert len(keys) == 1 and "secret" not in keys[0] and keys[0]["prefix"] == api.key_a[:12]
    assert api.client.post(f"/v1/keys/{keys[0]['id']}/revoke", headers=api.h()).status_code == 200
    assert api.client.get("/v1/jobs", headers=api.h()).status_code == 401


def test_session_cookie_needs_csrf_on_unsafe_methods(api) -> None:
    c = api.client
    r = c.post("/v1/session", json={"api_key": api.key_a})
    assert r.status_code == 200 and SESSION_COOKIE in r.cookies
    csrf = r.json()["csrf_token"]
    assert c.get("/v1/jobs").status_code == 200  # cookie alone for safe methods
    body = {"text": "hello", "subject_id": "sub_missing"}
    no_csrf = c.post("/v1/animations", json=body)
    assert no_csrf.status_code == 403 and no_csrf.json()["code"] == "csrf-failed"
    wrong = c.post("/v1/animations", json=body, headers={CSRF_HEADER: "x" + csrf})
    assert wrong.status_code == 403
    ok = c.post("/v1/animations", json=body, headers={CSRF_HEADER: csrf})
    assert ok.status_code == 404  # got past auth: the subject does not exist
    cookie = r.cookies[SESSION_COOKIE]
    # change a fully significant base64 character of the signature (the last one may carry only padding
    # bits, and "xx" could equal what was there): the old "[:-2] + 'xx'" left it valid about 1 time in 256
    swapped = "A" if cookie[-2] != "A" else "B"
    c.cookies.set(SESSION_COOKIE, cookie[:-2] + swapped + cookie[-1])
    assert c.get("/v1/jobs").status_code == 401  # tampered signature


def test_admin_scope(api) -> None:
    assert api.client.get("/v1/tenants", headers=api.h()).status_code == 403
    r = api.client.post("/v1/tenants", json={"name": "New"}, headers=api.h(api.admin))
    assert r.status_code == 201
    new_key = r.json()["key"]["secret"]
    assert new_key.startswith("psfa_")
    assert api.client.get("/v1/subjects", headers=api.h(new_key)).json()["items"] == []
    names = [t["name"] for t in api.client.get("/v1/tenants", headers=api.h(api.admin)).json()]
    assert "New" in names


def test_key_creation_and_idempotency(api) -> None:
    h = api.h(api.admin, **{"Idempotency-Key": "mk1"})
    r = api.client.post("/v1/tenants/ten_b/keys", json={"name": "second"}, headers=h)
    assert r.status_code == 201 and r.json()["tenant_id"] == "ten_b"
    assert api.client.get("/v1/jobs", headers=api.h(r.json()["secret"])).status_code == 200
    again = api.client.post("/v1/tenants/ten_b/keys", json={"name": "second"}, headers=h)
    assert again.status_code == 409  # the secret is shown once: a replay cannot return it
    other = api.client.post("/v1/tenants/ten_b/keys", json={"name": "third"}, headers=h)
    assert other.status_code == 422 and other.json()["code"] == "idempotency-key-reused"
    assert api.client.post("/v1/tenants/nope/keys", json={}, headers=api.h(api.admin)).status_code == 404
    assert api.client.post("/v1/tenants/ten_b/keys", json={}, headers=api.h()).status_code == 403
