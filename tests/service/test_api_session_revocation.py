"""Sign-out ends the session on the server (issue 16, item 6): a copy of the cookie taken before
``DELETE /v1/session`` (or the dashboard's log-out form) is refused afterwards, by every API process."""

from __future__ import annotations

from fastapi.testclient import TestClient

from psfa.settings import Settings
from service.app import create_app
from service.auth import CSRF_HEADER, SESSION_COOKIE


def _sign_in(client: TestClient, key: str) -> tuple[str, str]:
    r = client.post("/v1/session", json={"api_key": key})
    assert r.status_code == 200, r.text
    return r.cookies[SESSION_COOKIE], r.json()["csrf_token"]


def _with_cookie(app, cookie: str) -> TestClient:
    """Another browser (or an attacker) holding a copy of the cookie."""
    client = TestClient(app, follow_redirects=False)
    client.cookies.set(SESSION_COOKIE, cookie)
    return client


def _assert_refused(client: TestClient) -> None:
    r = client.get("/v1/jobs")
    assert r.status_code == 401, r.text
    assert r.headers["content-type"].startswith("application/problem+json")
    assert r.json()["type"] == "https://psfa.dev/problems/unauthorized" and "signed out" in r.json()["detail"]
    page = client.get("/admin")
    assert page.status_code == 303 and page.headers["location"].startswith("/admin/login")


def test_sign_out_revokes_the_copied_cookie(api) -> None:
    cookie, csrf = _sign_in(api.client, api.admin)
    copy = _with_cookie(api.app, cookie)
    assert copy.get("/v1/jobs").status_code == 200 and copy.get("/admin").status_code == 200
    r = api.client.delete("/v1/session", headers={CSRF_HEADER: csrf})
    assert r.status_code == 204
    _assert_refused(copy)
    assert copy.delete("/v1/session", headers={CSRF_HEADER: csrf}).status_code == 401  # no second sign-out
    assert api.client.get("/v1/jobs", headers=api.h()).status_code == 200  # the API key itself still works


def test_dashboard_log_out_form_revokes_the_copied_cookie(api) -> None:
    cookie, csrf = _sign_in(api.client, api.admin)
    copy = _with_cookie(api.app, cookie)
    r = api.client.post("/admin/logout", data={"csrf_token": csrf}, follow_redirects=False)
    assert r.status_code == 303
    _assert_refused(copy)


def test_sign_out_ends_only_that_session(api) -> None:
    first, csrf = _sign_in(api.client, api.key_a)
    other = TestClient(api.app)
    second, _ = _sign_in(other, api.key_a)
    assert first != second
    assert api.client.delete("/v1/session", headers={CSRF_HEADER: csrf}).status_code == 204
    assert _with_cookie(api.app, first).get("/v1/jobs").status_code == 401
    assert _with_cookie(api.app, second).get("/v1/jobs").status_code == 200


def test_sign_out_holds_in_every_api_process(api, settings_env) -> None:
    """A second app on the same registry stands for a second API process: it shares nothing with the
    first but the database."""
    second_app = create_app(Settings(data_dir=settings_env, bootstrap_dev_keys=False), migrate=False)
    try:
        cookie, csrf = _sign_in(api.client, api.admin)
        elsewhere = _with_cookie(second_app, cookie)
        assert elsewhere.get("/v1/jobs").status_code == 200
        assert api.client.delete("/v1/session", headers={CSRF_HEADER: csrf}).status_code == 204
        _assert_refused(elsewhere)
    finally:
        second_app.state.registry.dispose()


def test_sign_out_with_a_key_header_also_ends_the_cookie_it_sends(api) -> None:
    cookie, _ = _sign_in(api.client, api.key_a)
    copy = _with_cookie(api.app, cookie)
    assert api.client.delete("/v1/session", headers=api.h()).status_code == 204
    assert copy.get("/v1/jobs").status_code == 401
