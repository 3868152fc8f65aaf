"""Where a poll's and a short animation's milliseconds go (issue 19): ``python -m service.bench_profile
OUT [--repeats N]``, the profile table of docs/benchmarks/service.md.

Every step is timed in this process on a fresh data dir with the code the service runs (the median of
``repeats`` runs, after one untimed run): the poll's authentication, database reads, serialisation and
logging, and the animation's upload checks, registry writes, broker publish, model loading, feature
extraction, inference and artifact writes. The HTTP stack is what the end-to-end figures of
``service.bench_latency`` add on top.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from service.bench_latency import speech_10s
from service.domain.routing import task_for_kind

log = logging.getLogger(__name__)


def _median(fn, repeats: int) -> float:
    """Median wall time of ``fn()`` in ms over ``repeats`` runs, after one untimed run."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return round(statistics.median(times) * 1e3, 3)


def _asgi_get(app, path: str, headers: list[tuple[bytes, bytes]]):
    """One in-process ASGI GET (no socket): the app's own cost."""
    async def call() -> int:
        scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "GET",
                 "scheme": "http", "path": path, "raw_path": path.encode(), "query_string": b"",
                 "root_path": "", "headers": headers, "client": ("127.0.0.1", 1), "server": ("127.0.0.1", 80),
                 "state": {}}
        status = []

        async def receive():
            return {"type": "http.request", "body": b"", "more_body": False}

        async def send(m):
            if m["type"] == "http.response.start":
                status.append(m["status"])

        await app(scope, receive, send)
        return status[0]

    return call


def profile(work: Path, repeats: int = 20) -> dict:
    from fastapi.encoders import jsonable_encoder
    from sqlalchemy import select

    from psfa.settings import Settings
    from service import poll
    from service.app import create_app
    from service.auth import create_key, create_tenant, hash_key, lookup_key
    from service.domain.envelopes import render_job
    from service.registry.ids import new_id
    from service.registry.models import Job, JobLog
    from service.schemas.jobs import JobEnvelope

    out: dict = {"repeats": repeats, "loadavg": list(os.getloadavg())}
    settings = Settings(data_dir=work / "data", bootstrap_dev_keys=False)
    app = create_app(settings)
    reg = app.state.registry
    create_tenant(reg, "Bench", "bench")
    key, _ = create_key(reg, "bench", "bench")
    job_id = new_id("job")
    with reg.session() as s:
        s.add(Job(id=job_id, tenant_id="bench", kind="animate", input={"source": "text", "text": "x"}))
        for i in range(5):
            s.add(JobLog(job_id=job_id, message=f"line {i}"))

    # ---- GET /v1/jobs/{id} (ms per request)
    g: dict = {}
    g["auth: key hash + cache hit"] = _median(lambda: app.state.key_cache.get(hash_key(key)), repeats * 50)
    g["auth: key lookup in the registry (cache miss)"] = _median(lambda: lookup_key(reg, key), repeats)

    def orm_get():
        with reg.session() as s:
            return s.get(Job, job_id)

    def orm_lines():
        with reg.session() as s:
            return list(s.scalars(select(JobLog.message).where(JobLog.job_id == job_id)
                                  .order_by(JobLog.id.desc()).limit(20)))

    def core_both():
        with reg.engine.connect() as conn:
            return poll.read_job(conn, job_id), poll.log_lines(conn, job_id)

    from service.auth import Principal

    reader = poll.JobReader(reg.engine)
    admin = Principal("bench", "k", ("read",), False)
    g["db: ORM session + Session.get (before)"] = _median(orm_get, repeats * 10)
    g["db: ORM log-lines query (before)"] = _median(orm_lines, repeats * 10)
    g["db: Core job row + log lines (the route now)"] = _median(core_both, repeats * 10)
    g["db: raw pooled cursor, job row + log lines (fast path)"] = _median(
        lambda: reader.read(job_id, admin, None), repeats * 10)
    g["db: raw pooled cursor, job row only (304)"] = _median(lambda: reader.read(job_id, admin, '*'), repeats * 10)
    with reg.session() as s:
        job = s.get(Job, job_id)
        env = render_job(s, job)
    g["serialisation: envelope model + jsonable_encoder + json.dumps"] = _median(
        lambda: json.dumps(jsonable_encoder(JobEnvelope.of(job, env.logs)), separators=(",", ":")), repeats * 10)
    g["serialisation: envelope model + pydantic JSON (FastAPI 0.168, fast path)"] = _median(
        lambda: JobEnvelope.of(job, env.logs).model_dump_json(), repeats * 10)
    access = logging.getLogger("psfa.bench.access")
    access.propagate = False
    handler = logging.StreamHandler(open(os.devnull, "w"))
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    access.addHandler(handler)
    access.setLevel(logging.INFO)
    g["logging: one access-log line at INFO"] = _median(
        lambda: access.info('%s - "%s %s HTTP/%s" %d', "127.0.0.1:5000", "GET", f"/v1/jobs/{job_id}", "1.1", 200),
        repeats * 50)
    headers = [(b"host", b"x"), (b"authorization", f"Bearer {key}".encode())]
    call = _asgi_get(app, f"/v1/jobs/{job_id}", headers)
    slow = create_app(settings.model_copy(update={"poll_fast_path": False}), migrate=False)
    slow.state.key_cache = app.state.key_cache
    slow_call = _asgi_get(slow, f"/v1/jobs/{job_id}", headers)
    loop = asyncio.new_event_loop()
    assert loop.run_until_complete(call()) == 200 and loop.run_until_complete(slow_call()) == 200
    g["app: whole ASGI call through FastAPI (route, deps, thread pool, middlewares)"] = _median(
        lambda: loop.run_until_complete(slow_call()), repeats * 10)
    g["app: whole ASGI call, fast path (200)"] = _median(lambda: loop.run_until_complete(call()), repeats * 10)
    cond = _asgi_get(app, f"/v1/jobs/{job_id}", headers + [(b"if-none-match", b"*")])
    g["app: whole ASGI call, fast path (304)"] = _median(lambda: loop.run_until_complete(cond()), repeats * 10)
    out["get_job_ms"] = g

    # ---- 10 s of audio -> NPZ (ms per step)
    a: dict = {}
    wav = work / "speech10.wav"
    wav.write_bytes(speech_10s())
    from psfa.audio.decode import load_audio
    from psfa.audio.embedding import SpeechEmbedding
    from psfa.audio.features import Concat, get_featurizer
    from psfa.inference.generate import audio_to_windows, generate
    from psfa.pipeline import animate_loaded, default_base_model
    from psfa.training.checkpoint import load_checkpoint
    from service.media import check_audio
    from service.registry import jobs as jobstate
    from worker.celery_app import EMBEDDED_POLL_S

    storage = app.state.storage
    a["upload: probe (check_audio)"] = _median(lambda: check_audio(wav, 600), repeats)
    a["upload: store the input (local storage)"] = _median(lambda: storage.put_file("bench/input.wav", wav), repeats)

    def new_job():
        j = Job(id=new_id("job"), tenant_id="bench", kind="animate", input={"source": "audio"})
        with reg.session() as s:
            s.add(j)
        return j.id

    a["registry: insert the job (one transaction)"] = _median(new_job, repeats)
    claimed = [new_id("job") for _ in range(repeats + 1)]
    for jid in claimed:
        with reg.session() as s:
            s.add(Job(id=jid, tenant_id="bench", kind="animate", input={"source": "audio"}))
    it = iter(claimed)
    a["registry: claim (worker)"] = _median(lambda: jobstate.claim(reg, next(it), "bench:1", 30), repeats)
    a["registry: one progress write (6 per job)"] = _median(
        lambda: jobstate.renew(reg, claimed[0], "bench:1", 30, "animate", 50.0), repeats)
    a["registry: one log line (4 per job)"] = _median(lambda: jobstate.add_log(reg, claimed[0], "stage x"), repeats)
    t0 = time.perf_counter()
    app.state.celery.send_task(task_for_kind("animate"), args=["job_none"], queue="bench-profile")
    a["broker: publish to the filesystem broker (first, connects)"] = round((time.perf_counter() - t0) * 1e3, 3)
    a["broker: publish to the filesystem broker"] = _median(
        lambda: app.state.celery.send_task(task_for_kind("animate"), args=["job_none"], queue="bench-profile"), repeats)
    a["broker: worker's polling interval (filesystem transport; wait 0..interval; was 200)"] = EMBEDDED_POLL_S * 1e3
    a["API: Prefer-wait loop interval (queue path; wait 0..interval)"] = 50.0
    local = work / "download.wav"
    a["worker: download the input + decode (load_audio)"] = _median(
        lambda: (storage.download_to("bench/input.wav", local), load_audio(local)), repeats)
    audio = load_audio(wav)
    base = default_base_model()
    a["model loading: checkpoint (cold)"] = _median(lambda: load_checkpoint(base), max(3, repeats // 4))
    from psfa.audio import embedding

    def cold_featurizer():
        embedding._sessions.cache_clear()
        embedding._shared_session.cache_clear()
        embedding._dither_prefix.cache_clear()
        return get_featurizer("logmel+speechemb")

    a["model loading: featurizer logmel+speechemb (cold: ONNX sessions, silence)"] = _median(
        cold_featurizer, max(3, repeats // 4))
    ck = load_checkpoint(base)
    feat = get_featurizer(ck.featurizer)
    assert isinstance(feat, Concat)  # the base model's logmel+speechemb
    a["features: logmel"] = _median(lambda: feat.parts[0](audio), repeats)
    emb = SpeechEmbedding()
    emb.shared = False
    a["features: speechemb, one CNN run per window (before)"] = _median(lambda: emb(audio), max(3, repeats // 4))
    emb.shared = True
    a["features: speechemb, whole-sequence passes (now)"] = _median(lambda: emb(audio), repeats)
    windows, _ = audio_to_windows(audio, feat)
    style = np.zeros(ck.model.config.decomposition.style_dim, np.float32)
    from psfa.training.device import torch_threads

    with torch_threads(max(2, os.cpu_count() or 1)):
        a["inference: the network, torch's default threads (before)"] = _median(
            lambda: generate(ck.model, windows, style, feat.silence), repeats)
    with torch_threads(settings.inference_threads or None):
        a[f"inference: the network, {settings.inference_threads or 'default'} thread(s) (now)"] = _median(
            lambda: generate(ck.model, windows, style, feat.silence), repeats)
    anim = animate_loaded(audio, ck, feat, style)
    npz = work / "animation.npz"
    a["artifact: NPZ, deflated (before)"] = _median(lambda: anim.save_npz(npz, compressed=True), repeats)
    a["artifact: NPZ, stored (now)"] = _median(lambda: anim.save_npz(npz), repeats)
    a["artifact: store the NPZ (local storage)"] = _median(lambda: storage.put_file("bench/out.npz", npz), repeats)
    out["animate_10s_ms"] = a
    loop.close()
    reg.dispose()
    out["loadavg_end"] = list(os.getloadavg())
    return out


def markdown(results: dict) -> str:
    lines = ["| `GET /v1/jobs/{id}` step | ms |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in results["get_job_ms"].items()]
    lines += ["", "| 10 s of audio -> NPZ step | ms |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in results["animate_10s_ms"].items()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m service.bench_profile")
    p.add_argument("out_dir", type=Path)
    p.add_argument("--repeats", type=int, default=20)
    a = p.parse_args(argv)
    logging.basicConfig(level="WARNING")
    work = Path(tempfile.mkdtemp(prefix="psfa-profile-"))
    try:
        results = profile(work, a.repeats)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / "service-profile.json").write_text(json.dumps(results, indent=2))
    sys.stdout.write(markdown(results))


if __name__ == "__main__":
    main()
