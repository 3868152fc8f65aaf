"""The whole job system on real parts: Redis broker, a Celery worker subprocess, psfa doing the work.

End to end (enroll a real clip with the ``tiny`` preset, animate a speech clip to NPZ + MP4), cancel a
running job, and SIGKILL the worker in the middle of training.
"""

from __future__ import annotations

import io
import json
import time

import av
import numpy as np
import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

TERMINAL = ("succeeded", "failed", "canceled")


def _wait(stack, job_id: str, until=lambda j: j["status"] in TERMINAL, timeout: float = 240.0):
    seen = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = stack.api.client.get(f"/v1/jobs/{job_id}", headers=stack.api.h()).json()
        seen.append((job["status"], job["progress"]["stage"], job["progress"]["percent"]))
        if until(job):
            return job, seen
        time.sleep(0.25)
    raise AssertionError(f"job {job_id} stuck at {seen[-3:]}\n{stack.worker_log()}")


def _enroll(stack, video, name="ted"):
    with open(video, "rb") as f:
        r = stack.api.client.post("/v1/subjects", headers=stack.api.h(), data={"name": name, "preset": "tiny"},
                                  files={"video": ("v.mp4", f, "video/mp4")})
    assert r.status_code == 201, r.text
    return r.json()


@pytest.fixture(scope="module")
def enrolled(stack, shared_data, artifacts_dir):
    created = _enroll(stack, shared_data / "videos" / "v_tedlieu_01.mp4")
    job, seen = _wait(stack, created["job"]["id"], timeout=400)
    logs = stack.api.client.get(job["urls"]["logs"], headers=stack.api.h()).json()
    (artifacts_dir / "service-enroll-job.json").write_text(json.dumps({"job": job, "logs": logs}, indent=2))
    assert job["status"] == "succeeded", (job["error"], stack.worker_log())
    return created, job, seen


def test_enroll_reports_progress_and_registers_a_style(stack, enrolled) -> None:
    created, job, seen = enrolled
    running = [p for st, _, p in seen if st == "running"]
    stages = {stage for st, stage, _ in seen if st == "running"}
    assert len(set(running)) >= 3 and running == sorted(running), seen  # progress moved forward only
    assert {"track", "train"} & stages, stages
    subject = stack.api.client.get(f"/v1/subjects/{created['subject']['id']}", headers=stack.api.h()).json()
    assert subject["status"] == "ready" and len(subject["style_versions"]) == 1
    version = subject["style_versions"][0]
    assert version["version"] == 1 and version["code_dim"] > 0 and version["id"] == job["output"]["style_version_id"]
    assert subject["quality"], "tracking quality is reported"
    if version["preview_url"]:  # the preview needs EGL; without it the job logs why
        r = stack.api.client.get(version["preview_url"], headers=stack.api.h())
        assert r.status_code == 200 and r.content[4:8] == b"ftyp"
    else:
        assert "preview_error" in job["output"], job["output"]


def _animate_audio(stack, subject_id: str, audio, outputs: str) -> dict:
    """POST an audio file for animation and wait for the job; it must succeed."""
    with open(audio, "rb") as f:
        r = stack.api.client.post("/v1/animations", headers=stack.api.h(Prefer="wait=120"),
                                  data={"subject_id": subject_id, "outputs": outputs},
                                  files={"audio": ("speech" + audio.suffix, f)})
    assert r.status_code in (200, 202), r.text
    job, _ = _wait(stack, r.json()["id"])
    assert job["status"] == "succeeded", (job["error"], stack.worker_log())
    return job


def test_animate_audio_to_npz_and_mp4(stack, enrolled, shared_data) -> None:
    audio = shared_data / "audio" / "a_en_jfk.flac"
    job = _animate_audio(stack, enrolled[0]["subject"]["id"], audio, "npz,mp4")
    with av.open(str(audio)) as c:
        seconds = float(c.duration) / 1e6
    expected = round(seconds * 25)
    assert abs(job["output"]["frames"] - expected) <= 1
    npz = stack.api.client.get(job["urls"]["artifacts"]["npz"], headers=stack.api.h())
    assert npz.status_code == 200
    with np.load(io.BytesIO(npz.content), allow_pickle=False) as d:
        assert abs(d["displacements"].shape[0] - expected) <= 1
    mp4 = stack.api.client.get(job["urls"]["artifacts"]["mp4"], headers=stack.api.h())
    assert mp4.status_code == 200
    with av.open(io.BytesIO(mp4.content)) as c:
        frames = sum(1 for _ in c.decode(video=0))
        assert c.streams.audio, "the MP4 carries the speech"
    assert abs(frames - expected) <= 1
    part = stack.api.client.get(job["urls"]["artifacts"]["mp4"], headers=stack.api.h(Range="bytes=0-99"))
    assert part.status_code == 206 and len(part.content) == 100


def test_animate_to_arkit_weights_through_the_worker(stack, enrolled, shared_data, tmp_path) -> None:
    """outputs=arkit through Redis and the Celery worker: the JSON weights, the Live Link Face CSV and
    the GLB with ARKit-named morph targets, all of the NPZ's frames, and the weights those the solver
    gives for the NPZ's animation (what a client re-solving the mesh output would get)."""
    from psfa.export.animation import Animation
    from psfa.export.arkit import ARKIT_NAMES, solve_animation

    job = _animate_audio(stack, enrolled[0]["subject"]["id"], shared_data / "audio" / "a_en_ljspeech_LJ001-0001.wav",
                         "npz,arkit")
    urls = job["urls"]["artifacts"]
    assert {"npz", "arkit", "arkit-csv", "arkit-glb"} <= set(urls), urls

    def get(key: str) -> bytes:
        resp = stack.api.client.get(urls[key], headers=stack.api.h())
        assert resp.status_code == 200, resp.text
        return resp.content

    (tmp_path / "a.npz").write_bytes(get("npz"))
    anim = Animation.load_npz(tmp_path / "a.npz")
    doc = json.loads(get("arkit"))
    weights = np.asarray(doc["weights"], np.float32)
    assert doc["names"] == list(ARKIT_NAMES) and doc["fps"] == job["output"]["fps"] == anim.fps
    assert weights.shape == (anim.num_frames, 52) and weights.min() >= 0.0 and weights.max() <= 1.0
    np.testing.assert_allclose(weights, solve_animation(anim).weights, atol=1e-4)
    csv_lines = get("arkit-csv").decode().splitlines()
    assert csv_lines[0].startswith("Timecode,BlendShapeCount,") and len(csv_lines) == anim.num_frames + 1
    glb = get("arkit-glb")
    assert glb[:4] == b"glTF" and b'"jawOpen"' in glb and b'"mouthClose"' in glb


def test_cached_animate_equals_the_pipeline(stack, enrolled, shared_data) -> None:
    from sqlalchemy import select

    from psfa import pipeline
    from psfa.audio.decode import load_audio
    from service.registry.models import StyleVersion
    from worker import inference
    from worker.context import WorkerContext

    _, job, _ = enrolled
    reg, storage = stack.api.app.state.registry, stack.api.app.state.storage
    with reg.session() as s:
        sv = s.scalar(select(StyleVersion).where(StyleVersion.id == job["output"]["style_version_id"]))
    ck = storage.local_path(sv.checkpoint_key)
    audio = load_audio(shared_data / "audio" / "a_en_ljspeech_LJ001-0001.wav")
    ctx = WorkerContext(stack.settings, reg, storage)
    a = inference.animate(ctx, audio, ck, sv.code)
    with inference.inference_threads(ctx):  # the same torch threads: sums split across threads differ in
        b = pipeline.animate(audio, ck, sv.code)  # the last bits on some CPUs (1e-6 mm on an AVX2 EPYC)
    assert inference.load(ctx, ck) is inference.load(ctx, ck)  # loaded once
    np.testing.assert_array_equal(a.displacements, b.displacements)
    np.testing.assert_array_equal(a.identity, b.identity)
    assert a.topology == b.topology and a.fps == b.fps


def test_text_animation_with_webhook(stack, enrolled) -> None:
    import threading
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from service.webhooks import tenant_secret, verify

    got = []

    class Hook(BaseHTTPRequestHandler):
        def do_POST(self):
            body = self.rfile.read(int(self.headers["Content-Length"]))
            got.append((dict(self.headers), body))
            self.send_response(500 if len(got) == 1 else 204)  # first delivery fails: retried
            self.end_headers()

        def log_message(self, *a):
            pass

    server = ThreadingHTTPServer(("127.0.0.1", 0), Hook)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        created, _, _ = enrolled
        r = stack.api.client.post("/v1/animations", headers=stack.api.h(Prefer="wait=60"), json={
            "text": "Hello there, this is a test.", "subject_id": created["subject"]["id"], "outputs": ["npz"],
            "webhook": f"http://127.0.0.1:{server.server_port}/hook"})
        job, _ = _wait(stack, r.json()["id"])
        assert job["status"] == "succeeded", job["error"]
        speech = stack.api.client.get(job["urls"]["artifacts"]["speech"], headers=stack.api.h())
        assert speech.status_code == 200 and speech.headers["content-type"].startswith("audio/wav")
        with av.open(io.BytesIO(speech.content)) as c:  # the synthesized speech the frames go with
            assert abs(float(c.duration) / 1e6 * 25 - job["output"]["frames"]) <= 1
        deadline = time.monotonic() + 30
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(got) == 2, got
        headers, body = got[1]
        secret = tenant_secret(stack.settings, "ten_a")
        assert verify(secret, headers["PSFA-Webhook-Id"], headers["PSFA-Signature"], body)
        assert not verify(secret, headers["PSFA-Webhook-Id"], headers["PSFA-Signature"], body + b" ")
        assert b'"job.succeeded"' in body and job["id"].encode() in body
    finally:
        server.shutdown()


def test_cancel_running_enroll(stack, short_clip) -> None:
    created = _enroll(stack, short_clip, "cancel-me")
    job_id = created["job"]["id"]
    _wait(stack, job_id, until=lambda j: j["status"] in TERMINAL or (j["status"] == "running"
                                                                    and j["progress"]["percent"] > 3.5), timeout=120)
    r = stack.api.client.post(f"/v1/jobs/{job_id}/cancel", headers=stack.api.h())
    assert r.status_code == 202
    job, _ = _wait(stack, job_id, timeout=60)
    assert job["status"] == "canceled" and job["error"]["code"] == "canceled"
    subject = stack.api.client.get(f"/v1/subjects/{created['subject']['id']}", headers=stack.api.h()).json()
    assert subject["status"] == "failed" and subject["style_versions"] == []


def test_kill9_worker_during_training_then_recover(stack, short_clip) -> None:
    created = _enroll(stack, short_clip, "crash")
    job_id = created["job"]["id"]
    job, _ = _wait(stack, job_id, until=lambda j: j["status"] in TERMINAL or (
        j["status"] == "running" and j["progress"]["stage"] in ("prepare", "train")), timeout=180)
    assert job["status"] == "running", job
    stack.kill9(stack.workers[0])
    # nothing half-made is visible while no worker runs
    subject = stack.api.client.get(f"/v1/subjects/{created['subject']['id']}", headers=stack.api.h()).json()
    assert subject["style_versions"] == [] and subject["status"] == "enrolling"
    stack.start_worker("w2")
    job, _ = _wait(stack, job_id, timeout=240)
    assert job["status"] == "succeeded", (job["error"], stack.worker_log())
    assert job["attempts"] == 2
    logs = stack.api.client.get(f"/v1/jobs/{job_id}/logs", headers=stack.api.h()).json()["items"]
    assert any("was lost" in e["message"] for e in logs), logs
    assert any("reusing the tracking" in e["message"] for e in logs), logs  # attempt 2 did not re-track
    subject = stack.api.client.get(f"/v1/subjects/{created['subject']['id']}", headers=stack.api.h()).json()
    assert subject["status"] == "ready" and len(subject["style_versions"]) == 1
