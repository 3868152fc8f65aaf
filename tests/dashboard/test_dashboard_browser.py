"""The admin dashboard and the tenant page in a real browser (Debian chromium through Playwright),
against the real app under uvicorn with a real Celery worker.

Order matters only for speed: the quick jobs (a failing and a canceled enrollment) run first, the full
enroll -> preview -> animate -> download flow last.
"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.integration]

TERMINAL = ("succeeded", "failed", "canceled")

# every visible control; radios count per group (Tab enters a group once, arrows move inside it)
_CONTROLS_JS = """() => {
  const sel = 'a[href], button, input:not([type=hidden]), select, textarea, video[controls], summary';
  const vis = el => !el.disabled && el.getClientRects().length > 0 && getComputedStyle(el).visibility !== 'hidden'
                    && !el.closest('[hidden], template');
  return Array.from(document.querySelectorAll(sel)).filter(vis).map((el, i) => {
    el.dataset.ftid = String(i);
    return {id: String(i), tag: el.tagName.toLowerCase(), type: el.type || '', name: el.name || '',
            group: el.type === 'radio' ? 'radio:' + el.name : '', text: (el.textContent || el.id || '').trim().slice(0, 40)};
  });
}"""

_UNLABELLED_JS = """() => {
  const bad = [];
  for (const el of document.querySelectorAll('input:not([type=hidden]), select, textarea, progress, video')) {
    if (el.closest('template, [hidden]')) continue;
    const named = (el.labels && el.labels.length) || el.getAttribute('aria-label') || el.getAttribute('aria-labelledby')
                  || (el.tagName === 'VIDEO' && el.getAttribute('aria-describedby'));
    if (!named) bad.push(el.outerHTML.slice(0, 120));
  }
  for (const el of document.querySelectorAll('button, a[href]')) {
    if (el.closest('template, [hidden]')) continue;
    if (!(el.textContent.trim() || el.getAttribute('aria-label'))) bad.push(el.outerHTML.slice(0, 120));
  }
  return bad;
}"""


class Console:
    """Collects console errors and uncaught exceptions of a page."""

    def __init__(self, page) -> None:
        self.errors: list[str] = []
        page.on("console", lambda m: self.errors.append(f"console: {m.text}") if m.type == "error" else None)
        page.on("pageerror", lambda e: self.errors.append(f"pageerror: {e}"))


def _page(browser, width: int = 1200):
    ctx = browser.new_context(viewport={"width": width, "height": 900}, accept_downloads=True)
    page = ctx.new_page()
    page.set_default_timeout(20000)
    return ctx, page, Console(page)


def _login(page, live, area: str, key: str) -> None:
    page.goto(f"{live.url}/{area}")
    assert page.url.startswith(f"{live.url}/{area}/login"), page.url
    page.get_by_label("API key").fill(live.keys[key])
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(re.compile(rf"{re.escape(live.url)}/{area}/?(\?.*)?$"))


def _shot(page, artifacts_dir: Path, name: str) -> None:
    page.screenshot(path=str(artifacts_dir / f"dashboard-{name}.png"), full_page=True)


def _check_accessible(page) -> None:
    """Every control labelled; Tab reaches every visible control; no horizontal overflow."""
    assert page.evaluate(_UNLABELLED_JS) == []
    controls = page.evaluate(_CONTROLS_JS)
    wanted = {c["group"] or c["id"] for c in controls}
    by_id = {c["id"]: c for c in controls}
    reached: set[str] = set()
    page.evaluate("() => { document.activeElement && document.activeElement.blur(); window.scrollTo(0, 0); }")
    page.focus("body")
    for _ in range(len(controls) * 3 + 10):
        page.keyboard.press("Tab")
        fid = page.evaluate("() => document.activeElement && document.activeElement.dataset.ftid || ''")
        if fid in by_id:
            reached.add(by_id[fid]["group"] or fid)
        if reached >= wanted:
            break
    missing = [by_id.get(w, {"group": w}) for w in wanted - reached]
    assert not missing, f"Tab never reached: {missing}"


def _check_phone(page, artifacts_dir: Path, name: str) -> None:
    page.set_viewport_size({"width": 375, "height": 800})
    page.wait_for_timeout(100)
    width = page.evaluate("() => document.documentElement.scrollWidth")
    _shot(page, artifacts_dir, f"{name}-phone")
    page.set_viewport_size({"width": 1200, "height": 900})
    assert width <= 375, f"{name}: the page is {width} px wide at a 375 px viewport"


def _row(page, job_id: str, scope: str = ""):
    return page.locator(f'{scope} [data-job="{job_id}"]'.strip()).first


def test_login_refuses_tenant_key_and_checks_csrf(live, browser, artifacts_dir) -> None:
    ctx, page, console = _page(browser)
    try:
        page.goto(f"{live.url}/admin")
        _shot(page, artifacts_dir, "login")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "login")
        page.get_by_label("API key").fill(live.keys["a"])
        page.get_by_role("button", name="Sign in").click()
        assert "not an admin key" in page.locator("#login-error").inner_text()
        # a forged login post without the form's token is refused
        r = ctx.request.post(f"{live.url}/admin/login", form={"api_key": live.keys["admin"], "csrf_token": "x"},
                             max_redirects=0)
        assert r.status == 403
        # an API call with the cookie but without X-CSRF-Token is refused
        _login(page, live, "admin", "admin")
        r = ctx.request.post(f"{live.url}/admin/api/jobs/job_nope/retry")
        assert r.status == 403 and r.json()["code"] == "csrf-failed"
        _shot(page, artifacts_dir, "overview-empty")
        page.get_by_role("button", name="Log out").click()
        page.wait_for_url(re.compile(r".*/admin/login$"))
        page.goto(f"{live.url}/admin/jobs")
        assert "/admin/login" in page.url
        assert console.errors == []
    finally:
        ctx.close()


def test_failed_job_shows_its_error_and_can_be_retried(live, browser, artifacts_dir, faceless_video) -> None:
    created = live.enroll("a", faceless_video, "Nobody")
    job_id = created["job"]["id"]
    job = live.wait_job(job_id, lambda j: j["status"] in TERMINAL, 90)
    assert job["status"] == "failed", job
    ctx, page, console = _page(browser)
    try:
        _login(page, live, "admin", "admin")
        failure = page.locator(f'#failures-table [data-failed-job="{job_id}"]')
        assert job["error"]["code"] in failure.locator(".job-error").inner_text()
        assert job["error"]["detail"][:30] in failure.inner_text()
        assert int(page.locator('[data-count="failed"] .num').inner_text()) >= 1
        assert page.locator("#workers-table tbody tr").count() >= 1  # the live worker's heartbeat
        _shot(page, artifacts_dir, "overview")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "overview")

        page.goto(f"{live.url}/admin/jobs")
        page.get_by_label("Status").select_option("failed")
        page.get_by_label("Tenant").select_option("ten_a")
        page.get_by_role("button", name="Filter").click()
        page.wait_for_url(re.compile(r".*status=failed.*"))
        rows = page.locator("#jobs-table tbody tr")
        assert rows.count() >= 1
        assert all(rows.nth(i).get_attribute("data-status") == "failed" for i in range(rows.count()))
        row = _row(page, job_id, "#jobs-table")
        assert job["error"]["code"] in row.locator(".job-error").inner_text()
        _shot(page, artifacts_dir, "jobs-failed")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "jobs")

        page.goto(f"{live.url}/admin/subjects")
        assert page.locator(f'#subjects-table [data-subject="{job["subject_id"]}"]').count() == 1
        _shot(page, artifacts_dir, "subjects")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "subjects")

        page.goto(f"{live.url}/admin/jobs/{job_id}")
        logs = page.locator("#job-logs")
        assert "failed" in logs.inner_text()
        _shot(page, artifacts_dir, "job-detail")
        _check_accessible(page)
        page.get_by_role("button", name="Retry job").click()
        page.locator("#notice a").wait_for()
        new_id = page.locator("#notice a").inner_text()
        assert new_id.startswith("job_") and new_id != job_id
        retried = live.job(new_id)
        assert retried["input"]["retry_of"] == job_id and retried["kind"] == "enroll"
        assert retried["subject_id"] == job["subject_id"]
        live.api("POST", f"/v1/jobs/{new_id}/cancel", "admin")  # it would fail the same way; free the worker
        assert console.errors == []
    finally:
        ctx.close()


def test_cancel_a_running_job(live, browser, artifacts_dir, shared_data) -> None:
    created = live.enroll("b", shared_data / "videos" / "v_tedlieu_01.mp4", "Ted to cancel")
    job_id = created["job"]["id"]
    ctx, page, console = _page(browser)
    try:
        _login(page, live, "admin", "admin")
        page.goto(f"{live.url}/admin/jobs?kind=enroll")
        row = _row(page, job_id, "#jobs-table")
        # the live progress bar moves while the job runs
        page.wait_for_function(
            f"() => {{ const r = document.querySelector('#jobs-table [data-job=\"{job_id}\"]');"
            " return r && r.dataset.status === 'running' && r.querySelector('progress').value > 0; }",
            timeout=60000)
        _shot(page, artifacts_dir, "jobs-running")
        row.get_by_role("button", name=f"Cancel job {job_id}").click()
        page.wait_for_function(
            f"() => document.querySelector('#jobs-table [data-job=\"{job_id}\"]').dataset.status === 'canceled'",
            timeout=60000)
        assert row.locator(".job-status").inner_text() == "canceled"
        assert row.get_by_role("button", name=f"Cancel job {job_id}").is_hidden()
        assert live.job(job_id)["status"] == "canceled"
        assert console.errors == []
    finally:
        ctx.close()


def test_tenant_page_shows_only_that_tenants_subjects(live, browser, artifacts_dir, faceless_video) -> None:
    for key in ("a", "b"):  # the earlier tests made one in each tenant, unless they were skipped
        if not live.api("GET", "/v1/subjects", key)["items"]:
            job = live.enroll(key, faceless_video, f"Fallback {key}")["job"]
            live.api("POST", f"/v1/jobs/{job['id']}/cancel", "admin")
    subjects_a = {s["id"] for s in live.api("GET", "/v1/subjects", "a")["items"]}
    subjects_b = {s["id"] for s in live.api("GET", "/v1/subjects", "b")["items"]}
    ctx, page, console = _page(browser)
    try:
        _login(page, live, "app", "b")
        shown = set(page.locator("#subjects-table tbody tr").evaluate_all("rs => rs.map(r => r.dataset.subject)"))
        assert shown == subjects_b
        html = page.content()
        assert not any(sid in html for sid in subjects_a)
        jobs_b = {j["id"] for j in live.api("GET", "/v1/jobs", "b")["items"]}
        shown_jobs = set(page.locator("#jobs-table tbody tr").evaluate_all("rs => rs.map(r => r.dataset.job)"))
        assert shown_jobs == jobs_b
        _shot(page, artifacts_dir, "app-home")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "app-home")
        own = sorted(subjects_b)[0]
        page.goto(f"{live.url}/app/subjects/{own}")
        assert page.locator("h1").inner_text().startswith(live.api("GET", f"/v1/subjects/{own}", "b")["name"])
        _shot(page, artifacts_dir, "app-subject")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "app-subject")
        # another tenant's subject and job pages are not found, and the admin area stays closed
        other = sorted(subjects_a)[0]
        assert page.goto(f"{live.url}/app/subjects/{other}").status == 404
        assert page.goto(f"{live.url}/admin").url.startswith(f"{live.url}/admin/login")
        console.errors = [e for e in console.errors if "404" not in e]  # the two refusals above
        assert console.errors == []
    finally:
        ctx.close()


def test_enroll_upload_preview_animate_download(live, browser, artifacts_dir, shared_data, tmp_path) -> None:
    video = shared_data / "videos" / "v_andrewng_01.mp4"
    ctx, page, console = _page(browser)
    try:
        _login(page, live, "admin", "admin")
        page.goto(f"{live.url}/admin/upload")
        _check_accessible(page)
        page.get_by_label("Name of the person").fill("Andrew")
        page.get_by_label("Talking video").set_input_files(str(video))
        page.get_by_label("Training preset").select_option("tiny")
        page.get_by_role("button", name="Upload and enroll").click()
        page.locator("#enroll-result").wait_for(state="visible", timeout=60000)
        assert page.locator("#upload-progress").evaluate("p => p.value") == 100
        assert "Uploaded" in page.locator("#upload-status").inner_text()
        job_el = page.locator("#enroll-result [data-job]")
        job_id = job_el.get_attribute("data-job")
        assert job_id.startswith("job_")
        seen = set()
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            status = job_el.get_attribute("data-status")
            seen.add((status, job_el.locator(".job-stage").inner_text(),
                      job_el.locator("progress").evaluate("p => Math.round(p.value)")))
            if status in TERMINAL:
                break
            page.wait_for_timeout(400)
        _shot(page, artifacts_dir, "upload-done")
        assert status == "succeeded", f"{live.job(job_id)}\n{live.log_tail()}"
        assert job_el.locator("progress").evaluate("p => p.value") == 100
        stages = {s for st, s, _ in seen if st == "running"}
        assert len(stages) >= 2, f"the live bar showed too few stages: {sorted(seen)}"
        assert any(0 < pct < 100 for st, _, pct in seen if st == "running"), sorted(seen)

        page.locator("#enroll-subject-link").click()
        page.wait_for_url(re.compile(r".*/admin/subjects/sub_.*"))
        video_el = page.locator("#preview-video")
        page.wait_for_function("() => document.querySelector('#preview-video').readyState >= 1", timeout=20000)
        duration = video_el.evaluate("v => v.duration")
        assert duration > 0
        video_el.evaluate("v => { v.muted = true; return v.play(); }")
        page.wait_for_function("() => document.querySelector('#preview-video').currentTime > 0.2", timeout=20000)
        assert page.locator("#quality-table tbody tr").count() > 0
        assert page.locator("#versions-table tbody tr").count() == 1
        assert page.locator('#downloads-table [data-kind="preview-mp4"]').count() == 1
        _shot(page, artifacts_dir, "subject")
        _check_accessible(page)
        _check_phone(page, artifacts_dir, "subject")

        # typed text -> MP4, and an uploaded audio file -> NPZ (both run at once on the 2-process worker)
        page.get_by_label("Text to speak").fill("The quick brown fox jumps over the lazy dog.")
        page.get_by_role("checkbox", name="npz").uncheck()
        page.get_by_role("button", name="Animate").click()
        page.locator("#animate-status").filter(has_text="started").wait_for()
        text_job = page.locator("#animate-status").inner_text().split()[2]
        page.get_by_label("An audio file").check()
        assert page.get_by_label("Text to speak").is_hidden()
        page.get_by_label("Audio file (WAV").set_input_files(str(shared_data / "audio" / "a_en_voca_test_sentence.wav"))
        page.get_by_label("Transcript (optional").fill("Severe myopia contributed to Ruth's inferiority complex.")
        page.get_by_role("checkbox", name="mp4").uncheck()
        page.get_by_role("checkbox", name="npz").check()
        page.get_by_role("button", name="Animate").click()
        page.locator("#animate-status").filter(has_text=re.compile(r"job_\w+ started")).filter(
            has_not_text=text_job).wait_for()
        audio_job = page.locator("#animate-status").inner_text().split()[2]
        assert page.locator("#animate-upload-progress").evaluate("p => p.value") == 100
        for jid in (text_job, audio_job):
            page.wait_for_function(
                f"() => ['succeeded','failed','canceled'].includes("
                f"document.querySelector('#subject-jobs [data-job=\"{jid}\"]').dataset.status)", timeout=120000)
            assert _row(page, jid, "#subject-jobs").get_attribute("data-status") == "succeeded", \
                f"{live.job(jid)}\n{live.log_tail()}"
        assert live.job(audio_job)["input"]["source"] == "audio"
        assert live.job(audio_job)["input"]["transcript"].startswith("Severe myopia")
        assert live.job(audio_job)["output"]["closures"]["segments"] >= 3  # m(yopia), (contri)b(uted), (co)mp(lex)
        assert _row(page, audio_job, "#subject-jobs").locator(".job-downloads").get_by_role("link", name="npz").count() == 1
        with page.expect_download() as dl:
            _row(page, text_job, "#subject-jobs").locator(".job-downloads").get_by_role("link", name="mp4").click()
        out = tmp_path / "animation.mp4"
        dl.value.save_as(out)
        head = out.read_bytes()[:12]
        assert out.stat().st_size > 1000 and head[4:8] == b"ftyp"
        _shot(page, artifacts_dir, "subject-animated")
        assert console.errors == []
    finally:
        ctx.close()
