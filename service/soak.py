"""A soak of the real service (``psfa bench soak --minutes 10``; ``python -m service.soak``).

Runs ``python -m service`` as ``make up`` does (API + the supervised embedded worker, SQLite, the
filesystem broker, a local artifact store) on a fresh data dir holding one ready subject (the shipped
base checkpoint: no enrollment), then drives mixed traffic from several client threads for the given
time: each *client* posts an animation (text as JSON, or an uploaded WAV), polls ``GET /v1/jobs/{id}``
until it ends and downloads its NPZ; some text posts are repeated with their Idempotency-Key; a
*reader* thread reads old jobs and job lists meanwhile.

The speech comes from a fixed set (:data:`SENTENCES`, :data:`WAV_SECONDS`), each animated in the
warm-up, several at once so that every process that animates sees each, so the memory figures show
growth per request (a leak), not the one-time fill of the shape-keyed caches (oneDNN primitives, the
ONNX runtime arena), which grow with every new input length up to their caps (about +440 MiB over the
first 150 distinct lengths in one worker process, then flat). The warm-up starts once the health says
every worker and the API's fast path have loaded their models: before that the fast path, still
loading, leaves inputs to the worker and first meets them in the measured traffic. Then the same mix
runs for ``settle_s`` unmeasured (:attr:`SoakConfig.settle_s`: the heaps' one-time growth under
concurrent jobs). The results say
which process ran how many warm-up and measured jobs, and the anonymous part of each process's memory
beside its resident total.

Afterwards it checks that no job was lost (every id a POST returned ends ``succeeded``) or duplicated
(the registry holds exactly those jobs, each run once with one artifact per output, replays answered
the same id), and reports per request kind the count, errors and p50/p99 latency, and the resident
memory of the service processes before (after the warm-up) and after.
"""

from __future__ import annotations

import argparse
import io
import json
import logging
import os
import random
import shutil
import tempfile
import threading
import time
import uuid
import wave
from collections import defaultdict
from dataclasses import asdict, dataclass, field
from pathlib import Path

import httpx
import numpy as np

from service.procmem import memory

log = logging.getLogger(__name__)

TERMINAL = ("succeeded", "failed", "canceled")
SUBJECT_ID = "sub_soak"
SENTENCES = ("hello there, how are you today", "the quick brown fox jumps over the lazy dog",
             "please call me back when you can", "we will meet at noon by the river",
             "this is a short test of the animation service", "numbers like seven and eleven")
#: lengths of the uploaded WAVs (fixed tones): with SENTENCES, the whole set of inputs of a soak
WAV_SECONDS = (1.0, 1.7, 2.6)
#: memory growth a soak may show after its warm-up (MiB): the API process; the API and workers together
MAX_GROWTH_MIB = (64.0, 128.0)


@dataclass(frozen=True)
class SoakConfig:
    """Size and mix of a soak."""

    minutes: float = 10.0
    clients: int = 4
    """Closed-loop client threads: post, poll until done, download."""
    readers: int = 1
    """Threads reading old jobs and job lists (``reader_rps`` requests per second each)."""
    reader_rps: float = 10.0
    upload_share: float = 0.25
    """Share of the animations posted as an uploaded WAV (the rest: text)."""
    replay_share: float = 0.2
    """Share of the text posts sent a second time with the same Idempotency-Key."""
    poll_interval_s: float = 0.25
    job_timeout_s: float = 180.0
    seed: int = 0
    sample_s: float = 5.0
    """How often the service's memory is sampled."""
    settle_s: float = 30.0
    """Seconds of the measured mix run after the warm-up and before the first memory sample, not counted:
    besides the caches the warm-up fills, the processes' heaps grow once under concurrent jobs and keep
    what they grew (glibc raises its mmap threshold as large blocks are freed, then keeps freed heap):
    a 10-minute soak measured without it saw a worker's resident set swing 708-789 MiB over its first
    40 s, then hold at ~785 for nine minutes."""


@dataclass
class Tally:
    """Requests of one kind: latencies of the answered ones, statuses, transport errors."""

    latencies: list[float] = field(default_factory=list)
    statuses: dict[int, int] = field(default_factory=lambda: defaultdict(int))
    transport_errors: int = 0

    def summary(self) -> dict:
        lat = np.asarray(self.latencies) * 1e3
        pct = (lambda q: round(float(np.percentile(lat, q)), 1)) if lat.size else (lambda q: None)
        return {"count": len(self.latencies) + self.transport_errors,
                "server_errors": sum(n for s, n in self.statuses.items() if s >= 500),
                "client_errors": sum(n for s, n in self.statuses.items() if 400 <= s < 500),
                "transport_errors": self.transport_errors, "p50_ms": pct(50), "p99_ms": pct(99),
                "max_ms": round(float(lat.max()), 1) if lat.size else None,
                "statuses": {str(k): v for k, v in sorted(self.statuses.items())}}


class Recorder:
    """Thread-safe tallies by request kind, plus the ids of created jobs and idempotency replays."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.kinds: dict[str, Tally] = defaultdict(Tally)
        self.jobs: dict[str, str] = {}
        """job id -> how it was posted (``text``/``upload``)."""
        self.replay_mismatches: list[tuple[str, str]] = []
        self.replays = 0
        self.stuck: set[str] = set()

    def call(self, kind: str, send) -> httpx.Response | None:
        t0 = time.perf_counter()
        try:
            r = send()
        except httpx.HTTPError as e:
            log.warning("%s: %s: %s", kind, type(e).__name__, e)
            with self.lock:
                self.kinds[kind].transport_errors += 1
            return None
        with self.lock:
            tally = self.kinds[kind]
            tally.latencies.append(time.perf_counter() - t0)
            tally.statuses[r.status_code] += 1
        if r.status_code >= 500:
            log.warning("%s: %d %s", kind, r.status_code, r.text[:300])
        return r


def _wav_bytes(seconds: float) -> bytes:
    """A mono 16 kHz WAV of a modulated tone."""
    t = np.arange(int(seconds * 16000)) / 16000
    audio = 0.2 * np.sin(2 * np.pi * 150 * t) * (0.6 + 0.4 * np.sin(2 * np.pi * 3 * t))
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((audio * 32767).astype("<i2").tobytes())
    return buf.getvalue()


def seed_subject(data_dir: Path, tenant_id: str) -> None:
    """A ready subject whose style version is the shipped base checkpoint (uploaded through the
    artifact store interface, so any configured store works), with a zero style code."""
    from psfa.pipeline import default_base_model
    from psfa.settings import Settings
    from service.registry.db import Registry
    from service.registry.models import StyleVersion, Subject
    from service.storage import open_storage

    base = default_base_model()
    style_dim = int(json.loads((base / "config.json").read_text())["model"]["decomposition"]["style_dim"])
    settings = Settings(data_dir=data_dir, bootstrap_dev_keys=False)
    open_storage(settings.resolved_storage_url).put_dir("styles/base", base)
    registry = Registry(settings.resolved_database_url)
    try:
        with registry.session() as s:
            s.add(Subject(id=SUBJECT_ID, tenant_id=tenant_id, name="base", status="ready",
                          current_style_version_id="sty_soak"))
            s.flush()
            s.add(StyleVersion(id="sty_soak", tenant_id=tenant_id, subject_id=SUBJECT_ID, version=1,
                               code=[0.0] * style_dim, checkpoint_key="styles/base"))
    finally:
        registry.dispose()


class Traffic:
    """The client and reader threads against one running service."""

    def __init__(self, url: str, headers: dict[str, str], cfg: SoakConfig, rec: Recorder) -> None:
        self.url, self.headers, self.cfg, self.rec = url, headers, cfg, rec
        self.stop = threading.Event()
        self.wavs = [_wav_bytes(s) for s in WAV_SECONDS]

    def warm_up(self) -> None:
        """Animate every input of the set ``clients`` times at once, one input after the other: whatever
        runs animations (the worker, and the API itself where it has a fast path for short ones) loads
        its models and fills its caches for these lengths before anything is measured."""
        inputs = [{"text": s} for s in SENTENCES] + [{"wav": w} for w in self.wavs]
        for kwargs in inputs:
            def one() -> None:
                with httpx.Client(timeout=120) as client:
                    self.run_job(client, random.Random(), **kwargs)  # noqa: B023 - the threads are joined within this iteration

            threads = [threading.Thread(target=one) for _ in range(max(2, self.cfg.clients))]
            for th in threads:
                th.start()
            for th in threads:
                th.join(self.cfg.job_timeout_s + 30)

    def run_job(self, client: httpx.Client, rng: random.Random, text: str | None = None,
                wav: bytes | None = None) -> None:
        """One animation: post (text, maybe replayed; or an upload), poll to the end, download."""
        rec = self.rec
        if wav is None and text is None:
            if rng.random() < self.cfg.upload_share:
                wav = rng.choice(self.wavs)
            else:
                text = rng.choice(SENTENCES)
        if wav is not None:
            r = rec.call("post_upload", lambda: client.post(
                f"{self.url}/v1/animations", headers=self.headers, data={"subject_id": SUBJECT_ID, "outputs": "npz"},
                files={"audio": ("speech.wav", wav, "audio/wav")}))
            how = "upload"
        else:
            payload = {"text": text, "subject_id": SUBJECT_ID, "outputs": ["npz"]}
            headers = {**self.headers, "Idempotency-Key": f"soak-{uuid.uuid4().hex}"}
            r = rec.call("post_text", lambda: client.post(f"{self.url}/v1/animations", headers=headers, json=payload))
            how = "text"
            if r is not None and r.status_code == 202 and rng.random() < self.cfg.replay_share:
                again = rec.call("post_replay", lambda: client.post(f"{self.url}/v1/animations", headers=headers,
                                                                    json=payload))
                with rec.lock:
                    rec.replays += 1
                    if again is None or again.status_code not in (200, 202) or again.json()["id"] != r.json()["id"]:
                        rec.replay_mismatches.append((r.json()["id"], again.text[:200] if again is not None else ""))
        if r is None or r.status_code not in (200, 202):
            return
        job_id = r.json()["id"]
        with rec.lock:
            rec.jobs[job_id] = how
        deadline = time.monotonic() + self.cfg.job_timeout_s
        job = r.json()
        while job["status"] not in TERMINAL:
            if time.monotonic() > deadline:
                with rec.lock:
                    rec.stuck.add(job_id)
                return
            time.sleep(self.cfg.poll_interval_s)
            g = rec.call("get_job", lambda: client.get(f"{self.url}/v1/jobs/{job_id}", headers=self.headers))
            if g is not None and g.status_code == 200:
                job = g.json()
        if job["status"] == "succeeded":
            rec.call("get_artifact", lambda: client.get(self.url + job["urls"]["artifacts"]["npz"],
                                                       headers=self.headers))

    def run(self, seconds: float, sample=None) -> None:
        """The client and reader threads for ``seconds``, then stop them and wait for their jobs to end;
        ``sample(elapsed_s)`` is called every ``sample_s`` meanwhile."""
        self.stop = threading.Event()
        threads = ([threading.Thread(target=self.client_loop, args=(i,), daemon=True) for i in range(self.cfg.clients)]
                   + [threading.Thread(target=self.reader_loop, args=(i,), daemon=True)
                      for i in range(self.cfg.readers)])
        t0 = time.monotonic()
        for t in threads:
            t.start()
        while (elapsed := time.monotonic() - t0) < seconds:
            time.sleep(min(self.cfg.sample_s, seconds - elapsed))
            if sample is not None:
                sample(time.monotonic() - t0)
        self.stop.set()
        for t in threads:
            t.join(self.cfg.job_timeout_s + 30)

    def client_loop(self, i: int) -> None:
        rng = random.Random(self.cfg.seed * 1000 + i)
        with httpx.Client(timeout=60) as client:
            while not self.stop.is_set():
                self.run_job(client, rng)

    def reader_loop(self, i: int) -> None:
        rng = random.Random(self.cfg.seed * 1000 + 500 + i)
        period = 1.0 / self.cfg.reader_rps
        with httpx.Client(timeout=60) as client:
            while not self.stop.wait(period):
                with self.rec.lock:
                    ids = list(self.rec.jobs)
                if ids and rng.random() < 0.7:
                    job_id = rng.choice(ids)
                    self.rec.call("get_job", lambda: client.get(f"{self.url}/v1/jobs/{job_id}", headers=self.headers))  # noqa: B023 - called within this iteration
                elif rng.random() < 0.8:
                    self.rec.call("list_jobs", lambda: client.get(f"{self.url}/v1/jobs?limit=20", headers=self.headers))
                else:
                    self.rec.call("health", lambda: client.get(f"{self.url}/v1/health"))


def audit(data_dir: Path, tenant_id: str, rec: Recorder, warmup_jobs: set[str] | None = None) -> dict:
    """Lost and duplicated jobs, from the API's answers and the registry; which process ran the
    warm-up's jobs and the measured ones (``api@...`` the fast path, else a worker)."""
    from sqlalchemy import func, select

    from psfa.settings import Settings
    from service.registry.db import Registry
    from service.registry.models import Artifact, Job

    registry = Registry(Settings(data_dir=data_dir, bootstrap_dev_keys=False).resolved_database_url)
    try:
        with registry.session() as s:
            rows = {j.id: j for j in s.scalars(select(Job).where(Job.tenant_id == tenant_id, Job.kind == "animate"))}
            outputs = dict(s.execute(select(Artifact.job_id, func.count()).where(Artifact.kind == "npz")
                                     .group_by(Artifact.job_id)).all())
    finally:
        registry.dispose()
    posted, warmup = set(rec.jobs), warmup_jobs or set()
    lost = sorted(j for j in posted if j not in rows or rows[j].status != "succeeded")
    return {"jobs_posted": len(posted), "jobs_in_registry": len(rows),
            "succeeded": sum(1 for j in posted if j in rows and rows[j].status == "succeeded"),
            "by_source": {k: sum(1 for v in rec.jobs.values() if v == k) for k in ("text", "upload")},
            "lost": lost, "stuck_while_polling": sorted(rec.stuck),
            "unexpected_jobs": sorted(set(rows) - posted),
            "run_more_than_once": sorted(j for j in posted if j in rows and rows[j].attempts != 1),
            "wrong_output_count": sorted(j for j in posted if j in rows and rows[j].status == "succeeded"
                                         and outputs.get(j, 0) != 1),
            "replays": rec.replays, "replay_mismatches": rec.replay_mismatches,
            "warmup_by_process": _by_process(rows, posted & warmup),
            "measured_by_process": _by_process(rows, posted - warmup)}


def _by_process(rows: dict, ids: set[str]) -> dict[str, int]:
    """How many of the jobs ``ids`` each process ran, by the job's ``worker`` field."""
    counts: dict[str, int] = defaultdict(int)
    for j in ids:
        if j in rows:
            counts[rows[j].worker or "none"] += 1
    return dict(sorted(counts.items()))


def run_soak(cfg: SoakConfig, out_dir: Path | None = None, progress=None) -> dict:
    """Start the service, warm it up, run the traffic for ``cfg.minutes``, drain, audit, report.
    Writes ``results.json`` and ``report.md`` into ``out_dir`` when given."""
    from psfa.bench.machine import describe
    from service.bench import Server

    report = progress or (lambda stage, fraction: None)
    root = Path(tempfile.mkdtemp(prefix="psfa-soak-"))
    tenant = "bench"
    results: dict = {"config": asdict(cfg), "machine": describe(), "loadavg_start": _loadavg()}
    server = Server(root, worker=True, extra_env={"PSFA_LOG_LEVEL": "WARNING"})
    try:
        seed_subject(root, tenant)
        server.wait_worker()
        results["models_warm_wait_s"] = server.wait_warm()
        traffic = Traffic(server.url, server.headers, cfg, Recorder())
        t_warm = time.monotonic()
        traffic.warm_up()
        results["warmup_s"] = round(time.monotonic() - t_warm, 1)
        warmup_jobs = set(traffic.rec.jobs)
        if cfg.settle_s > 0:  # the measured mix, not measured: the allocators' one-time growth happens here
            traffic.run(cfg.settle_s)
        results["settle_s"] = cfg.settle_s
        rec = Recorder()  # the warm-up's and settling's requests are not counted; their jobs are audited
        rec.jobs, rec.replays = dict(traffic.rec.jobs), traffic.rec.replays
        rec.replay_mismatches, rec.stuck = traffic.rec.replay_mismatches, traffic.rec.stuck
        traffic.rec = rec
        results["memory_before"] = memory(server.proc.pid)
        timeline = [{"t_s": 0.0, **results["memory_before"]}]
        duration = cfg.minutes * 60

        def sample(elapsed: float) -> None:
            timeline.append({"t_s": round(elapsed, 1), **memory(server.proc.pid)})
            report("soak", min(1.0, elapsed / duration))

        t0 = time.monotonic()
        traffic.run(duration, sample)
        results["seconds"] = round(time.monotonic() - t0, 1)
        results["memory_after"] = memory(server.proc.pid)
        results["memory_peak_total_mib"] = max(m["total_mib"] for m in timeline)
        results["memory_timeline"] = timeline
        results["requests"] = {k: v.summary() for k, v in sorted(rec.kinds.items())}
        results["requests_total"] = sum(v["count"] for v in results["requests"].values())
        results["server_errors"] = sum(v["server_errors"] for v in results["requests"].values())
        results["transport_errors"] = sum(v["transport_errors"] for v in results["requests"].values())
        results["jobs"] = audit(root, tenant, rec, warmup_jobs)
        results["jobs"]["per_minute"] = round(results["jobs"]["jobs_posted"] / max(results["seconds"], 1) * 60, 1)
        before, after = results["memory_before"], results["memory_after"]
        results["memory_growth_mib"] = {k: round(after[k] - before[k], 1) for k in (
            "api_mib", "workers_mib", "total_mib", "api_anon_mib", "workers_anon_mib", "total_anon_mib")}
        results["service_log_tail"] = (root / "server.log").read_text(errors="replace")[-3000:]
    finally:
        server.stop()
        results["loadavg_end"] = _loadavg()
        shutil.rmtree(root, ignore_errors=True)
    if out_dir is not None:
        write_report(Path(out_dir), results)
    return results


def _loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def write_report(out_dir: Path, results: dict) -> None:
    from psfa.bench.machine import markdown_header
    from psfa.bench.report import table, write_markdown, write_results

    out_dir.mkdir(parents=True, exist_ok=True)
    write_results(out_dir / "results.json", {k: v for k, v in results.items() if k != "service_log_tail"})
    rows = [[k, v["count"], v["server_errors"], v["client_errors"], v["transport_errors"], v["p50_ms"], v["p99_ms"]]
            for k, v in results["requests"].items()]
    jobs, before, after = results["jobs"], results["memory_before"], results["memory_after"]
    text = (f"# Soak\n\n{markdown_header(results['machine'])} Load average {results['loadavg_start']} at the "
            f"start, {results['loadavg_end']} at the end.\n\n"
            f"{results['config']['clients']} clients and {results['config']['readers']} reader(s) for "
            f"{results['seconds']} s against `python -m service` (service/soak.py)"
            + (f", after a {results['settle_s']} s settling run of the same mix (not counted)" if results.get("settle_s")
               else "")
            + f": {results['requests_total']} requests, {results['server_errors']} server errors, "
            f"{results['transport_errors']} transport errors.\n\n"
            + table(["request", "count", "5xx", "4xx", "transport errors", "p50 ms", "p99 ms"], rows)
            + f"\n\nJobs: {jobs['jobs_posted']} posted ({jobs['by_source']}), {jobs['succeeded']} succeeded, "
            f"{len(jobs['lost'])} lost, {len(jobs['unexpected_jobs'])} unexpected in the registry, "
            f"{len(jobs['run_more_than_once'])} run more than once, {jobs['replays']} idempotent replays "
            f"({len(jobs['replay_mismatches'])} mismatched).\n\n"
            f"Resident memory (MiB) before / after: API {before['api_mib']} / {after['api_mib']}, workers "
            f"{before['workers_mib']} / {after['workers_mib']}, total {before['total_mib']} / {after['total_mib']} "
            f"(peak {results['memory_peak_total_mib']}).\n")
    if "total_anon_mib" in before:  # results of soaks from before these were recorded lack them
        text += (f"\nOf which anonymous (not file pages), before / after: API {before['api_anon_mib']} / "
                 f"{after['api_anon_mib']}, workers {before['workers_anon_mib']} / {after['workers_anon_mib']}.\n")
    if "warmup_by_process" in jobs:
        text += (f"\nJobs by the process that ran them (`api@...`: the API's fast path): warm-up "
                 f"{jobs['warmup_by_process']} after {results['models_warm_wait_s']} s waiting for warm models, "
                 f"measured {jobs['measured_by_process']}.\n")
    write_markdown(out_dir / "report.md", text)


def check(results: dict, max_api_growth_mib: float, max_total_growth_mib: float) -> list[str]:
    """What is wrong with a soak's results (empty: it passed): server or transport errors, lost,
    duplicated or repeated jobs, memory growth past the bounds."""
    jobs, growth = results["jobs"], results["memory_growth_mib"]
    problems = []
    if results["server_errors"] or results["transport_errors"]:
        problems.append(f"{results['server_errors']} server errors, {results['transport_errors']} transport errors")
    for name in ("lost", "unexpected_jobs", "run_more_than_once", "wrong_output_count", "replay_mismatches"):
        if jobs[name]:
            problems.append(f"{name}: {jobs[name][:10]}")
    if not jobs["jobs_posted"]:
        problems.append("no job was posted")
    if growth["api_mib"] > max_api_growth_mib:
        problems.append(f"the API grew {growth['api_mib']} MiB (bound {max_api_growth_mib})")
    if growth["total_mib"] > max_total_growth_mib:
        problems.append(f"the service grew {growth['total_mib']} MiB (bound {max_total_growth_mib})")
    return problems


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``psfa bench soak`` / ``python -m service.soak``."""
    p.add_argument("--minutes", type=float, default=10.0, help="traffic duration (default 10)")
    p.add_argument("--clients", type=int, default=SoakConfig.clients, help="closed-loop client threads")
    p.add_argument("--readers", type=int, default=SoakConfig.readers, help="threads reading jobs meanwhile")
    p.add_argument("--out", type=Path, default=Path("docs/benchmarks/soak"), help="results.json + report.md here")


def main_from_args(args: argparse.Namespace, progress=None) -> int:
    """Run a soak from parsed :func:`add_arguments` options; 0 when it passed its checks, else 1."""
    logging.getLogger("httpx").setLevel(logging.WARNING)  # not one line per request of the soak
    cfg = SoakConfig(minutes=args.minutes, clients=args.clients, readers=args.readers)
    results = run_soak(cfg, args.out, progress)
    problems = check(results, *MAX_GROWTH_MIB)
    for p in problems:
        log.error("soak: %s", p)
    log.info("soak: %d requests, %d server errors, %d jobs; wrote %s", results["requests_total"],
             results["server_errors"], results["jobs"]["jobs_posted"], args.out)
    return 1 if problems else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.soak", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    logging.basicConfig(level="INFO", format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return main_from_args(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
