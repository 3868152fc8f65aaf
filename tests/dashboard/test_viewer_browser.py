"""The dashboard's 3D pages in Debian chromium (Playwright) against the real app under uvicorn: the live
page streams a fake microphone (a WAV of real speech) through ``WS /v1/stream`` and the face moves; the
viewer plays an animation job's GLB with its audio. No console errors on either."""

from __future__ import annotations

import json
import shutil
import time
import uuid
from pathlib import Path

import pytest
from conftest import CHROMIUM, CHROMIUM_ARGS
from test_dashboard_browser import Console, _login

pytestmark = [pytest.mark.browser, pytest.mark.integration, pytest.mark.shared_data, pytest.mark.slow]

BASE_MODEL = Path(__file__).resolve().parents[2] / "psfa" / "assets" / "base"
SPEECH = "a_en_ljspeech_LJ001-0001.wav"
#: software WebGL (no GPU here), a fake microphone, sound without a user gesture
WEBGL_ARGS = [a for a in CHROMIUM_ARGS if a != "--disable-gpu"] + [
    "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--use-fake-ui-for-media-stream",
    "--use-fake-device-for-media-stream", "--autoplay-policy=no-user-gesture-required"]


@pytest.fixture(scope="module")
def subject(live) -> str:
    from service.registry.models import StyleVersion, Subject

    dest = live.data_dir / "artifacts" / "styles" / "base"
    if not dest.exists():
        shutil.copytree(BASE_MODEL, dest)
    dim = int(json.loads((BASE_MODEL / "config.json").read_text())["model"]["decomposition"]["style_dim"])
    with live.registry.session() as s:
        s.add(Subject(id="sub_live", tenant_id="ten_a", name="Base face", status="ready",
                      current_style_version_id="sty_live"))
        s.flush()
        s.add(StyleVersion(id="sty_live", tenant_id="ten_a", subject_id="sub_live", version=1, code=[0.0] * dim,
                           checkpoint_key="styles/base"))
    return "sub_live"


@pytest.fixture(scope="module")
def webgl_browser(shared_data):
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"no chromium at {CHROMIUM} (set PSFA_TEST_CHROMIUM)")
    from playwright.sync_api import sync_playwright

    wav = shared_data / "audio" / SPEECH
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True,
                               args=WEBGL_ARGS + [f"--use-file-for-fake-audio-capture={wav}"])
        yield b
        b.close()


def _page(browser):
    ctx = browser.new_context(viewport={"width": 1200, "height": 900})
    page = ctx.new_page()
    page.set_default_timeout(30000)
    return ctx, page, Console(page)


def test_the_live_page_streams_the_microphone_and_the_face_moves(live, subject, webgl_browser, artifacts_dir) -> None:
    ctx, page, console = _page(webgl_browser)
    try:
        _login(page, live, "app", "a")
        page.goto(f"{live.url}/app/live")
        page.get_by_label("Subject").select_option(subject)
        page.get_by_role("button", name="Stream the microphone").click()
        try:
            page.wait_for_function("() => Number(document.getElementById('live').dataset.frames) >= 75",
                                   timeout=60000)
        except Exception as exc:  # Playwright's timeout: say what the page shows
            raise AssertionError(f"state {page.locator('#live').get_attribute('data-state')} frames "
                                 f"{page.locator('#live').get_attribute('data-frames')}: "
                                 f"{page.locator('#live-status').inner_text()} {console.errors}\n{live.log_tail()}") from exc
        page.get_by_role("button", name="Stop").click()
        page.wait_for_function("() => document.getElementById('live').dataset.state === 'ended'", timeout=30000)
        motion = float(page.locator("#live").get_attribute("data-motion"))
        frames = int(page.locator("#live").get_attribute("data-frames"))
        page.screenshot(path=str(artifacts_dir / "dashboard-live.png"))
        assert frames >= 75 and motion > 0.5, (frames, motion)
        assert "latency p50" in page.locator("#live-status").inner_text()
        assert console.errors == [], console.errors
    finally:
        ctx.close()


def test_the_admin_live_page_streams_a_chosen_file(live, subject, webgl_browser, shared_data) -> None:
    """The other input of the live page, in the other dashboard: an audio file picked in the page is
    decoded in the browser, streamed through WS /v1/stream, and the face moves until the file ends."""
    ctx, page, console = _page(webgl_browser)
    try:
        _login(page, live, "admin", "admin")
        page.goto(f"{live.url}/admin/live")
        page.get_by_label("Subject").select_option(subject)
        page.set_input_files("#live-file", str(shared_data / "audio" / SPEECH))
        page.get_by_role("button", name="Stream the file").click()
        try:
            page.wait_for_function("() => document.getElementById('live').dataset.state === 'ended'",
                                   timeout=90000)
        except Exception as exc:
            raise AssertionError(f"state {page.locator('#live').get_attribute('data-state')} frames "
                                 f"{page.locator('#live').get_attribute('data-frames')}: "
                                 f"{page.locator('#live-status').inner_text()} {console.errors}\n{live.log_tail()}") from exc
        frames = int(page.locator("#live").get_attribute("data-frames"))
        motion = float(page.locator("#live").get_attribute("data-motion"))
        assert frames >= 140 and motion > 0.5, (frames, motion)  # LJ001-0001 is 9.7 s: ~240 frames
        assert console.errors == [], console.errors
    finally:
        ctx.close()


def _animate_glb(live, wav: Path, subject: str) -> str:
    boundary = uuid.uuid4().hex
    parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="subject_id"\r\n\r\n{subject}\r\n'.encode(),
             f'--{boundary}\r\nContent-Disposition: form-data; name="outputs"\r\n\r\nglb\r\n'.encode(),
             f'--{boundary}\r\nContent-Disposition: form-data; name="audio"; filename="s.wav"\r\n'
             f"Content-Type: audio/wav\r\n\r\n".encode() + wav.read_bytes() + b"\r\n", f"--{boundary}--\r\n".encode()]
    job = live.api("POST", "/v1/animations", "a", b"".join(parts), f"multipart/form-data; boundary={boundary}")
    done = live.wait_job(job["id"], lambda j: j["status"] in ("succeeded", "failed", "canceled"), 240)
    assert done["status"] == "succeeded", done
    return job["id"]


def test_the_viewer_plays_a_glb_with_its_audio(live, subject, webgl_browser, shared_data, artifacts_dir) -> None:
    job_id = _animate_glb(live, shared_data / "audio" / SPEECH, subject)
    ctx, page, console = _page(webgl_browser)
    try:
        _login(page, live, "app", "a")
        page.goto(f"{live.url}/app/jobs/{job_id}")
        page.get_by_role("link", name="Open in the 3D viewer").click()
        page.wait_for_function("() => document.getElementById('viewer').dataset.state === 'ready'")
        page.get_by_label("Wireframe").check()
        page.get_by_role("button", name="Play").click()
        page.wait_for_function("() => Number(document.getElementById('viewer').dataset.time) > 1.0", timeout=30000)
        seen = set()
        for _ in range(10):
            seen.add(page.locator("#viewer").get_attribute("data-motion"))
            time.sleep(0.1)
        audio_t = page.evaluate("() => document.getElementById('viewer-audio').currentTime")
        anim_t = float(page.locator("#viewer").get_attribute("data-time"))
        page.screenshot(path=str(artifacts_dir / "dashboard-viewer.png"))
        assert len(seen) > 3, seen  # the morph weights change while it plays
        assert abs(audio_t - anim_t) < 0.25, (audio_t, anim_t)  # the audio is the clock
        assert console.errors == [], console.errors
    finally:
        ctx.close()
