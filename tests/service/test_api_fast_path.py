"""The fast path of short animations (service/fast_animate.py) and warm processes (worker/warm.py): a
short animation runs in the API process on models loaded at start, with the same job record, limits,
idempotency and tenant rules; everything else, and anything under load, goes to the queue."""

from __future__ import annotations

import io
import json
import os
import shutil
from pathlib import Path

import pytest

from service.fast_animate import FastAnimator
from service.registry.models import Job, JobLog, StyleVersion, Subject, WorkerHeartbeat

BASE_MODEL = Path(__file__).resolve().parents[2] / "psfa" / "assets" / "base"


def _base_subject(api, tenant: str = "ten_a") -> str:
    """A ready subject whose style version is the shipped base checkpoint (rows and files only)."""
    dest = api.settings.data_dir / "artifacts" / "styles" / "base"
    if not dest.exists():
        shutil.copytree(BASE_MODEL, dest)
    dim = int(json.loads((BASE_MODEL / "config.json").read_text())["model"]["decomposition"]["style_dim"])
    with api.app.state.registry.session() as s:
        s.add(Subject(id=f"sub_fast_{tenant}", tenant_id=tenant, name="base", status="ready",
                      current_style_version_id=f"sty_fast_{tenant}"))
        s.flush()
        s.add(StyleVersion(id=f"sty_fast_{tenant}", tenant_id=tenant, subject_id=f"sub_fast_{tenant}", version=1,
                           code=[0.0] * dim, checkpoint_key="styles/base"))
    return f"sub_fast_{tenant}"


def _pair_subject(api, tenant: str = "ten_a") -> tuple[str, Path, list[float]]:
    """A ready subject whose style version is a pair: the shipped base with the companion base in its
    ``companion/`` folder (an enrollment's layout, psfa.inference.companion), each with a style of its
    own base; returns the subject, the local checkpoint folder and the style code."""
    dest = api.settings.data_dir / "artifacts" / "styles" / "pair"
    if not dest.exists():
        shutil.copytree(BASE_MODEL, dest)
        shutil.copytree(BASE_MODEL.parent / "base_phonectc", dest / "companion")
        for folder in (dest, dest / "companion"):  # what enroll keeps: the subject's code in each model
            meta = json.loads((folder / "meta.json").read_text())
            meta["style_code"] = next(iter(meta["styles"].values()))
            (folder / "meta.json").write_text(json.dumps(meta))
    code = json.loads((dest / "meta.json").read_text())["style_code"]
    with api.app.state.registry.session() as s:
        s.add(Subject(id=f"sub_pair_{tenant}", tenant_id=tenant, name="pair", status="ready",
                      current_style_version_id=f"sty_pair_{tenant}"))
        s.flush()
        s.add(StyleVersion(id=f"sty_pair_{tenant}", tenant_id=tenant, subject_id=f"sub_pair_{tenant}", version=1,
                           code=code, checkpoint_key="styles/pair"))
    return f"sub_pair_{tenant}", dest, code


@pytest.fixture()
def published(api, monkeypatch) -> list[str]:
    """Ids of the jobs the API published to the broker."""
    import service.routes.animations as route

    sent: list[str] = []
    monkeypatch.setattr(route, "enqueue", lambda celery, job, registry=None: sent.append(job.id) or True)
    return sent


@pytest.fixture()
def warm_api(api):
    sub = _base_subject(api)
    fast: FastAnimator = api.app.state.fast_animate
    fast.start()
    fast.ctx.warm.wait(300)
    assert fast.status()["warm"], fast.ctx.warm.info
    yield api, sub
    fast.stop()


def _post(api, sub: str, wav: Path, outputs: str = "npz", key: str | None = None, form: dict | None = None,
          **headers):
    with open(wav, "rb") as f:
        return api.client.post("/v1/animations", headers=api.h(key, **headers),
                               data={"subject_id": sub, "outputs": outputs, **(form or {})}, files={"audio": ("s.wav", f)})


def test_warm_up_loads_the_featurizer_and_the_current_styles(warm_api) -> None:
    api, _ = warm_api
    info = api.app.state.fast_animate.ctx.warm.info
    assert info["warm"] and "featurizer:logmel+speechemb" in info["models"] and "sty_fast_ten_a" in info["models"]
    health = api.client.get("/v1/health").json()["fast_path"]
    assert health["enabled"] and health["warm"] and health["slots"] == 1 and health["busy"] == 0


def test_a_short_animation_runs_in_the_api_with_the_same_record(warm_api, media, published) -> None:
    api, sub = warm_api
    r = _post(api, sub, media["wav"], **{"Prefer": "wait=60", "Idempotency-Key": "fast-1"})
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["status"] == "succeeded" and job["attempts"] == 1 and not published
    assert job["progress"] == {"stage": "done", "percent": 100.0}
    assert job["output"]["frames"] == 50 and job["output"]["artifacts"][0]["format"] == "npz"
    assert any(line.startswith("attempt 1 started on api@") for line in job["logs"]) and job["logs"][-1] == "succeeded"
    npz = api.client.get(job["urls"]["artifacts"]["npz"], headers=api.h())
    assert npz.status_code == 200 and npz.content[:2] == b"PK"
    with api.app.state.registry.session() as s:
        row = s.get(Job, job["id"])
        assert row.worker.startswith("api@") and row.lease_until is None and row.completed_at is not None
    # the same key replays the finished job (no second run); another tenant's key cannot see it
    again = _post(api, sub, media["wav"], **{"Prefer": "wait=60", "Idempotency-Key": "fast-1"})
    assert again.json()["id"] == job["id"] and api.app.state.fast_animate.ran == 1
    assert api.client.get(f"/v1/jobs/{job['id']}", headers=api.h(api.key_b)).status_code == 404
    # without Prefer: wait the answer is 202 at once and the job finishes on its own
    r = _post(api, sub, media["wav"])
    assert r.status_code in (200, 202)
    api.app.state.fast_animate.stop()  # waits for it
    assert api.client.get(f"/v1/jobs/{r.json()['id']}", headers=api.h()).json()["status"] == "succeeded"


def test_a_style_with_a_companion_animates_with_the_mean_of_both_models(api, media, published) -> None:
    """The worker's code (here on the fast path) warms both models of a paired style and returns the
    mean of their displacements, as ``psfa.pipeline.animate`` computes it."""
    import numpy as np

    from psfa.audio.decode import load_audio
    from psfa.pipeline import animate

    sub, folder, code = _pair_subject(api)
    fast: FastAnimator = api.app.state.fast_animate
    fast.start()
    try:
        fast.ctx.warm.wait(300)
        info = fast.ctx.warm.info
        assert info["warm"] and "sty_pair_ten_a+companion" in info["models"], info
        assert "featurizer:logmel+phonectc" in info["models"]
        r = _post(api, sub, media["wav"], **{"Prefer": "wait=60"})
        assert r.status_code == 200, r.text
        job = r.json()
        assert job["status"] == "succeeded" and job["output"]["models"] == 2 and not published
        npz = api.client.get(job["urls"]["artifacts"]["npz"], headers=api.h())
        got = np.load(io.BytesIO(npz.content))["displacements"]
    finally:
        fast.stop()
    want = animate(load_audio(media["wav"]), folder, code).displacements
    np.testing.assert_allclose(got, want, atol=1e-4)


def test_models_first_animates_a_paired_style_with_its_first_model(api, media, published) -> None:
    """``models=first`` (a latency-bound caller): the job runs the first model alone and says so; a bad
    value is a 422 problem and stores no job."""
    import numpy as np

    from psfa.audio.decode import load_audio
    from psfa.pipeline import animate

    sub, folder, code = _pair_subject(api)
    fast: FastAnimator = api.app.state.fast_animate
    fast.start()
    try:
        fast.ctx.warm.wait(300)
        r = _post(api, sub, media["wav"], form={"models": "first"}, **{"Prefer": "wait=60"})
        assert r.status_code == 200, r.text
        job = r.json()
        assert job["status"] == "succeeded" and job["output"]["models"] == 1 and job["input"]["models"] == "first"
        got = np.load(io.BytesIO(api.client.get(job["urls"]["artifacts"]["npz"], headers=api.h()).content))
        with api.app.state.registry.session() as s:
            before = s.query(Job).count()
        bad = _post(api, sub, media["wav"], form={"models": "both"})
        assert bad.status_code == 422 and bad.headers["content-type"].startswith("application/problem+json")
        assert bad.json()["type"].endswith("/validation-error") and "models must be one of all, first" in bad.json()["detail"]
        with api.app.state.registry.session() as s:
            assert s.query(Job).count() == before
    finally:
        fast.stop()
    want = animate(load_audio(media["wav"]), folder, code, models="first").displacements
    np.testing.assert_allclose(got["displacements"], want, atol=1e-4)
    both = animate(load_audio(media["wav"]), folder, code).displacements
    assert np.abs(both - want).mean() > 1e-4  # the two-model animation differs


def test_other_jobs_and_busy_slots_go_to_the_queue(warm_api, media, published) -> None:
    api, sub = warm_api
    fast = api.app.state.fast_animate
    slow_output = _post(api, sub, media["wav"], outputs="npz,obj")  # not a fast output
    assert slow_output.status_code == 202 and slow_output.json()["status"] == "queued"
    fast.settings = fast.settings.model_copy(update={"fast_animate_max_s": 1.0})
    long_audio = _post(api, sub, media["wav"])  # 2 s > the 1 s allowed now
    assert long_audio.json()["status"] == "queued"
    fast.settings = fast.settings.model_copy(update={"fast_animate_max_s": 30.0})
    assert fast._free.acquire(blocking=False)  # the only slot is busy: under load, the queue
    try:
        busy = _post(api, sub, media["wav"], **{"Prefer": "wait=1"})
        assert busy.status_code == 202 and busy.json()["status"] == "queued"
    finally:
        fast._free.release()
    assert published == [slow_output.json()["id"], long_audio.json()["id"], busy.json()["id"]]
    assert fast.status()["queued_instead"] >= 1
    # another tenant's subject is refused exactly as before (404, nothing created or run)
    other = _base_subject(api, "ten_b")
    r = _post(api, other, media["wav"])
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"


def test_a_cold_api_process_queues(api, media, published) -> None:
    sub = _base_subject(api)
    r = _post(api, sub, media["wav"])  # never started: not warm
    assert r.status_code == 202 and r.json()["status"] == "queued" and published == [r.json()["id"]]


def test_worker_warm_state_in_the_heartbeat_and_health(api) -> None:
    from worker import warm
    from worker.context import WorkerContext
    from worker.heartbeat import beat

    reg = api.app.state.registry
    beat(reg, "w1@host", ["cpu"])
    ctx = WorkerContext(api.settings, reg, api.app.state.storage)
    assert warm.report(ctx, "w1@host", {"warm": False, "models": []}, tries=1)
    assert api.client.get("/v1/health").json()["checks"]["workers"]["models"] == {"w1@host": "cold"}
    assert warm.report(ctx, "w1@host", {"warm": True, "models": ["x"], "seconds": 1.0}, tries=1)
    workers = api.client.get("/v1/health").json()["checks"]["workers"]
    assert workers["models"] == {"w1@host": "warm"} and workers["warm"] == 1
    beat(reg, "w1@host", ["cpu"], pool_pids={os.getpid() + 1})  # our pid is no pool process any more
    with reg.session() as s:
        assert s.get(WorkerHeartbeat, "w1@host").state == {}
    assert api.client.get("/v1/health").json()["checks"]["workers"]["models"] == {"w1@host": "warming"}
    with reg.session() as s:  # a new worker of the same name (another main pid) starts from nothing
        row = s.get(WorkerHeartbeat, "w1@host")
        row.pid, row.state = os.getpid() + 7, {"1": {"warm": True}}
    beat(reg, "w1@host", ["cpu"])
    with reg.session() as s:
        assert s.get(WorkerHeartbeat, "w1@host").state is None
    assert warm.summary(None) == "warming" and warm.prune({"5": {}, "6": {}}, {6}) == {"6": {}}
    assert warm.prune({"5": {}}, None) == {"5": {}}


def test_warm_up_without_styles_or_disabled(api) -> None:
    from worker import warm
    from worker.context import WorkerContext

    ctx = WorkerContext(api.settings.model_copy(update={"warm_models": False}), api.app.state.registry,
                        api.app.state.storage)
    assert warm.start(ctx) is None and not ctx.warm.started
    ctx.warm.wait()  # nothing started: returns at once
    ctx = WorkerContext(api.settings, api.app.state.registry, api.app.state.storage)
    info = warm.warm_up(ctx)
    # both bases' featurizers: the first request after an enrollment needs the companion's too
    assert info["warm"] and info["models"] == ["featurizer:logmel+speechemb", "featurizer:logmel+phonectc"]


def test_job_logs_of_a_fast_job_are_those_of_a_worker_job(warm_api, media, published) -> None:
    api, sub = warm_api
    job = _post(api, sub, media["wav"], **{"Prefer": "wait=60"}).json()
    with api.app.state.registry.session() as s:
        lines = [m for (m,) in s.query(JobLog.message).filter(JobLog.job_id == job["id"]).order_by(JobLog.id)]
    assert lines[0].startswith("attempt 1 started on api@")
    assert lines[1:] == ["stage prepare", "stage animate", "stage export", "succeeded"]


def test_text_and_transcripts_close_the_lips_on_their_bilabials(warm_api, tmp_path, published) -> None:
    """A text request closes the lips on the /p b m/ of its own text unless ``closures`` is ``off``; an
    uploaded recording does with a ``transcript`` field; the job's output says how many were closed and
    from which words; ``closures=recognise`` (speech recognition first) is queued, not run here; an
    over-long transcript or an unknown ``closures`` is refused before anything is stored."""
    pytest.importorskip("pocketsphinx")
    import numpy as np

    from psfa.data.synth import Subject, render_sentence
    from psfa.export.wav import write_wav

    api, sub = warm_api
    text = "Bring me the blue paper from the big brown box."
    r = api.client.post("/v1/animations", headers=api.h(Prefer="wait=60"), json={"text": text, "subject_id": sub})
    assert r.status_code == 200, r.text
    out = r.json()["output"]
    assert out["closures"]["segments"] >= 5 and out["closures"]["shape"] == "animation"  # the base: no enrollment
    r = api.client.post("/v1/animations", headers=api.h(Prefer="wait=60"),
                        json={"text": text, "subject_id": sub, "closures": "off"})
    assert r.status_code == 200 and "closures" not in r.json()["output"]

    wav = write_wav(tmp_path / "said.wav", render_sentence(text, Subject(id="S03"), seed=2).audio, 16000)
    with open(wav, "rb") as f:
        r = api.client.post("/v1/animations", headers=api.h(Prefer="wait=60"),
                            data={"subject_id": sub, "transcript": text}, files={"audio": ("s.wav", f)})
    assert r.status_code == 200, r.text
    job = r.json()
    assert job["input"]["transcript"] == text and job["output"]["closures"]["segments"] >= 5
    assert job["output"]["closures"]["words"] == "transcript" and np.isfinite(job["output"]["duration_s"])
    assert not published
    with open(wav, "rb") as f:
        r = api.client.post("/v1/animations", headers=api.h(), data={"subject_id": sub, "closures": "recognise"},
                            files={"audio": ("s.wav", f)})
    assert r.status_code == 202 and r.json()["input"]["closures"] == "recognise"
    assert published == [r.json()["id"]]  # recognition takes seconds: the queue, not the API process
    for data, word in (({"transcript": "b" * 20001}, "transcript"), ({"closures": "always"}, "closures")):
        with open(wav, "rb") as f:
            r = api.client.post("/v1/animations", headers=api.h(), data={"subject_id": sub, **data},
                                files={"audio": ("s.wav", f)})
        assert r.status_code == 422 and r.headers["content-type"].startswith("application/problem+json")
        assert word in r.json()["detail"]
    assert len(published) == 1
