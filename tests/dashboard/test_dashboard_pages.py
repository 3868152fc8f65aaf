"""Dashboard page logic without a browser (fast): sign-in, CSRF, redirects, tenant scoping, retry."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from psfa.settings import Settings
from service.app import create_app
from service.auth import create_key, create_tenant
from service.registry.models import Job, StyleVersion, Subject


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    """One app for the module (migrations take seconds); the retry test, which adds a job, runs last."""
    app = create_app(Settings(data_dir=tmp_path_factory.mktemp("pages") / "data", bootstrap_dev_keys=False))
    reg = app.state.registry
    for tid in ("ten_a", "ten_b", "admin"):
        create_tenant(reg, tid.upper(), tid)
    keys = {"a": create_key(reg, "ten_a", "a")[0], "b": create_key(reg, "ten_b", "b")[0],
            "admin": create_key(reg, "admin", "root", is_admin=True)[0]}
    with reg.session() as s:
        for t in ("a", "b"):
            s.add(Subject(id=f"sub_{t}", tenant_id=f"ten_{t}", name=f"Person {t}", status="failed", preset="tiny"))
            s.flush()
            s.add(Job(id=f"job_{t}1", tenant_id=f"ten_{t}", kind="enroll", subject_id=f"sub_{t}", status="failed",
                      queue="train", input={"subject_id": f"sub_{t}", "preset": "tiny"},
                      error={"code": "no-face", "detail": "no face here", "type": "x", "title": "No face"}))
            s.add(Job(id=f"job_{t}2", tenant_id=f"ten_{t}", kind="enroll", subject_id=f"sub_{t}", status="succeeded",
                      queue="train", input={"subject_id": f"sub_{t}"}))
        s.flush()
        s.add(StyleVersion(id="sty_a1", tenant_id="ten_a", subject_id="sub_a", version=1, code=[0.0], preset="fast",
                           checkpoint_key="k", job_id="job_a2",
                           metrics={"steps": 35, "steps_planned": 400, "budget_met": False}))
    yield app, keys
    reg.dispose()


def _login(client: TestClient, area: str, key: str, next_url: str | None = None):
    page = client.get(f"/{area}/login")
    token = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
    data = {"api_key": key, "csrf_token": token, **({"next": next_url} if next_url else {})}
    return client.post(f"/{area}/login", data=data, follow_redirects=False)


def _csrf(client: TestClient, path: str) -> str:
    return re.search(r'<meta name="csrf-token" content="([^"]+)"', client.get(path).text).group(1)


def test_pages_need_a_session_and_the_right_key(site) -> None:
    app, keys = site
    with TestClient(app) as c:
        for path in ("/admin", "/admin/jobs?status=failed", "/admin/subjects/sub_a", "/app"):
            r = c.get(path, follow_redirects=False)
            assert r.status_code == 303 and r.headers["location"].startswith(path.split("/")[1].join(["/", "/login?next="]))
        r = _login(c, "admin", keys["a"])
        assert r.status_code == 200 and "not an admin key" in r.text and "psfa_session" not in r.cookies
        r = _login(c, "admin", "psfa_wrong")
        assert "not valid" in r.text
        r = c.post("/admin/login", data={"api_key": keys["admin"], "csrf_token": "forged"}, follow_redirects=False)
        assert r.status_code == 403
        r = _login(c, "admin", keys["admin"], next_url="//evil.example/admin")
        assert r.status_code == 303 and r.headers["location"] == "/admin"
        with TestClient(app) as c2:
            r = _login(c2, "admin", keys["admin"], next_url="/admin/jobs?kind=enroll")
            assert r.headers["location"] == "/admin/jobs?kind=enroll"
        page = c.get("/admin")
        assert page.status_code == 200 and "job_a1" in page.text and "no-face: no face here" in page.text
        assert "default-src 'self'" in page.headers["content-security-policy"]
        assert c.post("/admin/logout", data={"csrf_token": "wrong"}).status_code == 403
        assert c.get("/admin").status_code == 200
        r = c.post("/admin/logout", data={"csrf_token": _csrf(c, "/admin")}, follow_redirects=False)
        assert r.status_code == 303
        assert c.get("/admin", follow_redirects=False).status_code == 303


#: every page of the two areas (the login forms aside), with made-up ids
PAGES = ("/admin", "/admin/jobs", "/admin/jobs/job_x", "/admin/jobs/job_x/viewer", "/admin/subjects",
         "/admin/subjects/sub_x", "/admin/upload", "/admin/live", "/app", "/app/subjects/sub_x", "/app/jobs/job_x",
         "/app/jobs/job_x/viewer", "/app/live")


def test_every_page_redirects_to_its_login_without_a_session(site) -> None:
    """Each page takes its session from a dependency: none (or a tenant's on an admin page) -> its login."""
    app, keys = site
    with TestClient(app) as anonymous, TestClient(app) as tenant:
        _login(tenant, "app", keys["a"])
        for client, areas in ((anonymous, ("admin", "app")), (tenant, ("admin",))):
            for path in (p for p in PAGES if p.split("/")[1] in areas):
                r = client.get(path, follow_redirects=False)
                area = path.split("/")[1]
                assert r.status_code == 303 and r.headers["location"] == f"/{area}/login?next={path}", path


def test_a_cut_fine_tuning_is_shown_on_the_subject_page(site) -> None:
    app, keys = site
    with TestClient(app) as c:
        assert _login(c, "admin", keys["admin"]).status_code == 303
        page = c.get("/admin/subjects/sub_a").text
        assert "Fine-tuning stopped at 35 of 400 planned steps" in page
        assert "Fine-tuning stopped" not in c.get("/admin/subjects/sub_b").text


def test_job_filters(site) -> None:
    app, keys = site
    with TestClient(app) as c:
        _login(c, "admin", keys["admin"])
        ids = lambda html: set(re.findall(r'<tr data-job="(job_\w+)"', html))  # noqa: E731
        assert ids(c.get("/admin/jobs").text) == {"job_a1", "job_a2", "job_b1", "job_b2"}
        assert ids(c.get("/admin/jobs?status=failed").text) == {"job_a1", "job_b1"}
        assert ids(c.get("/admin/jobs?status=failed&tenant=ten_b").text) == {"job_b1"}
        assert ids(c.get("/admin/jobs?subject=sub_a&kind=enroll").text) == {"job_a1", "job_a2"}
        assert ids(c.get("/admin/jobs?kind=animate").text) == set()
        assert ids(c.get("/admin/jobs?before=job_a2").text) == {"job_a1"}


def test_tenant_page_and_batch_poll_are_scoped(site) -> None:
    app, keys = site
    with TestClient(app) as c:
        assert _login(c, "app", keys["b"]).headers["location"] == "/app"
        home = c.get("/app").text
        assert "sub_b" in home and "job_b1" in home and "sub_a" not in home and "job_a1" not in home
        assert c.get("/app/subjects/sub_a").status_code == 404
        assert c.get("/app/jobs/job_a1").status_code == 404
        assert c.get("/app/subjects/sub_b").status_code == 200
        got = c.get("/dashboard-api/jobs?ids=job_a1,job_b1,job_b2,nope").json()["items"]
        assert {j["id"] for j in got} == {"job_b1", "job_b2"}
        assert c.get("/admin", follow_redirects=False).status_code == 303  # a tenant session is not an admin one


def test_retry_creates_a_new_job_once(site) -> None:
    app, keys = site
    reg = app.state.registry
    with TestClient(app) as c:
        _login(c, "admin", keys["admin"])
        assert c.post("/admin/api/jobs/job_a1/retry").status_code == 403  # no X-CSRF-Token
        h = {"X-CSRF-Token": _csrf(c, "/admin")}
        r = c.post("/admin/api/jobs/job_a1/retry", headers=h)
        assert r.status_code == 202, r.text
        new = r.json()
        assert new["id"] != "job_a1" and new["status"] == "queued" and new["input"]["retry_of"] == "job_a1"
        with reg.session() as s:
            row = s.get(Job, new["id"])
            assert row.tenant_id == "ten_a" and row.queue == "train"
            assert s.get(Subject, "sub_a").status == "enrolling"
        assert c.post("/admin/api/jobs/job_a1/retry", headers=h).status_code == 409  # the retry is pending
        assert c.post("/admin/api/jobs/job_a2/retry", headers=h).status_code == 409  # succeeded
        assert c.post("/admin/api/jobs/job_zz/retry", headers=h).status_code == 404
    with TestClient(app) as c:
        _login(c, "app", keys["a"])
        h = {"X-CSRF-Token": _csrf(c, "/app")}
        assert c.post("/admin/api/jobs/job_a1/retry", headers=h).status_code == 403  # admins only


def test_the_viewer_plays_a_text_jobs_speech_in_both_dashboards(site) -> None:
    """A text job has no uploaded audio: its viewer plays the synthesized speech (format ``speech``),
    not a silent GLB; the tenant's page and the admin page alike, and another tenant gets 404."""
    from service.registry.models import Artifact

    app, keys = site
    with app.state.registry.session() as s:
        s.add(Job(id="job_t1", tenant_id="ten_a", kind="animate", subject_id="sub_a", status="succeeded",
                  queue="animate", input={"source": "text", "text": "hi", "outputs": ["glb"]}))
        for art, kind, ext in (("art_t1glb", "glb", ".glb"), ("art_t1wav", "speech", ".wav")):
            s.add(Artifact(id=art, tenant_id="ten_a", job_id="job_t1", kind=kind, filename=f"a{ext}",
                           content_type="x", size=1, sha256="0" * 64, storage_key=f"k{ext}", meta={"format": kind}))
    for area, key in (("app", "a"), ("admin", "admin")):
        with TestClient(app) as c:
            _login(c, area, keys[key])
            page = c.get(f"/{area}/jobs/job_t1/viewer")
            assert page.status_code == 200, page.text
            assert 'data-glb="/v1/artifacts/art_t1glb"' in page.text
            assert 'src="/v1/artifacts/art_t1wav"' in page.text
    with TestClient(app) as c:
        _login(c, "app", keys["b"])
        assert c.get("/app/jobs/job_t1/viewer").status_code == 404
