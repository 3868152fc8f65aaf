"""Service benchmarks (``python -m service.bench OUT_DIR [--quick]``), figures for docs/benchmarks/service.md.

1. ``GET /v1/jobs/{id}``: throughput and latency against a real uvicorn process (keep-alive clients in
   threads on the same machine, so the client shares the CPU with the server).
2. Peak resident memory of the API process while a 100 MB file is uploaded (streamed by the client).
3. ``POST /v1/animations`` with 10 s of audio -> finished NPZ, warm worker, ``Prefer: wait`` (on a
   ``tiny`` subject, whose features are log-mel).
4. Upload of a 60 s video -> usable style with the ``fast`` preset (needs the base model), then 3. again
   on that subject: the mean of its two models (``animate_10s_fast``), then its first model alone
   (``models=first``: ``animate_10s_fast_first``).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import wave
from pathlib import Path

import httpx
import numpy as np

from psfa.bench.machine import cpu_model
from service.bench_service import free_port, health_is_warm, stop_group

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PSFA_SHARED_DATA", REPO.parent / "shared" / "data"))


class Server:
    """``python -m service`` in a subprocess on a fresh data dir."""

    def __init__(self, data_dir: Path, worker: bool, extra_env: dict | None = None) -> None:
        self.port = free_port()
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("PSFA_") or k == "PSFA_SHARED_DATA"}
        self.env.update({"PSFA_DATA_DIR": str(data_dir), "PSFA_PORT": str(self.port), "PSFA_LOG_LEVEL": "WARNING",
                         "PSFA_BOOTSTRAP_DEV_KEYS": "false", "PSFA_MAX_UPLOAD_MB": "200"})
        self.env.update(extra_env or {})
        self.key = subprocess.run([sys.executable, "-m", "service", "create-key", "--tenant", "bench"], cwd=REPO,
                                  env=self.env, capture_output=True, text=True, check=True).stdout.strip()
        args = [sys.executable, "-m", "service"] + ([] if worker else ["--no-worker"])
        self.log = open(data_dir / "server.log", "wb")
        self.proc = subprocess.Popen(args, cwd=REPO, env=self.env, stdout=self.log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.url = f"http://127.0.0.1:{self.port}"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/v1/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            raise RuntimeError("the service did not start: " + (data_dir / "server.log").read_text()[-2000:])
        self.headers = {"Authorization": f"Bearer {self.key}"}

    def wait_worker(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if httpx.get(self.url + "/v1/health", timeout=5).json()["checks"]["workers"]["ok"]:
                return
            time.sleep(0.3)
        raise RuntimeError("no worker heartbeat")

    def wait_warm(self, timeout: float = 180) -> float:
        """Wait until every worker and the API's fast path have loaded their models (a job sent before
        runs wherever is warm first, so that some process meets its inputs later); the seconds waited."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            if health_is_warm(httpx.get(self.url + "/v1/health", timeout=5).json()) is not False:
                return round(time.monotonic() - t0, 1)
            time.sleep(0.3)
        raise RuntimeError(f"the service's models were not warm in {timeout} s")

    def rss_peak_kib(self) -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
        return -1

    def rss_kib(self) -> int:
        for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
        return -1

    def stop(self) -> None:
        stop_group(self.proc, 30)
        self.log.close()


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(np.asarray(values), q))


def bench_get_job(server: Server, data_dir: Path, requests: int, concurrency: int) -> dict:
    """Latency (one client) and throughput (``concurrency`` clients) of ``GET /v1/jobs/{id}``."""
    from service.registry.db import Registry
    from service.registry.ids import new_id
    from service.registry.models import Job, JobLog

    reg = Registry(f"sqlite:///{data_dir / 'psfa.db'}")
    job_id = new_id("job")
    with reg.session() as s:
        s.add(Job(id=job_id, tenant_id="bench", kind="animate", input={"source": "text", "text": "x"}))
        for i in range(5):
            s.add(JobLog(job_id=job_id, message=f"line {i}"))
    reg.dispose()
    path = f"/v1/jobs/{job_id}"

    def worker(n: int, out: list[float]) -> None:
        # http.client on one keep-alive connection: far cheaper per request than httpx, so the client
        # takes less of the CPU it shares with the server
        import http.client

        conn = http.client.HTTPConnection("127.0.0.1", server.port, timeout=10)
        try:
            for i in range(n + 1):
                t = time.perf_counter()
                conn.request("GET", path, headers=server.headers)
                r = conn.getresponse()
                r.read()
                if i:
                    out.append(time.perf_counter() - t)
                assert r.status == 200, r.status
        finally:
            conn.close()

    single: list[float] = []
    worker(requests // 2, single)
    per: list[list[float]] = [[] for _ in range(concurrency)]
    threads = [threading.Thread(target=worker, args=(requests // concurrency, per[i])) for i in range(concurrency)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    lat = [x for p in per for x in p]
    return {"requests_sequential": len(single), "p50_ms_sequential": round(_pct(single, 50) * 1e3, 2),
            "p95_ms_sequential": round(_pct(single, 95) * 1e3, 2),
            "rps_sequential": round(len(single) / sum(single), 1),
            "concurrency": concurrency, "requests_concurrent": len(lat), "rps_concurrent": round(len(lat) / wall, 1),
            "p50_ms_concurrent": round(_pct(lat, 50) * 1e3, 2), "p95_ms_concurrent": round(_pct(lat, 95) * 1e3, 2),
            "p99_ms_concurrent": round(_pct(lat, 99) * 1e3, 2)}


def bench_upload_memory(server: Server, megabytes: int) -> dict:
    """Stream ``megabytes`` MB of a fake MP4 as a multipart upload; peak RSS of the API process."""
    boundary = "psfabenchboundary"
    head = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nbench\r\n"
            f"--{boundary}\r\nContent-Disposition: form-data; name=\"video\"; filename=\"big.mp4\"\r\n"
            "Content-Type: video/mp4\r\n\r\n").encode()
    tail = f"\r\n--{boundary}--\r\n".encode()
    chunk = b"\x00\x00\x00\x18ftypmp42" + bytes(1024 * 1024 - 12)
    total = len(head) + megabytes * len(chunk) + len(tail)

    def body():
        yield head
        for _ in range(megabytes):
            yield chunk
        yield tail

    before_rss, before_peak = server.rss_kib(), server.rss_peak_kib()
    samples: list[int] = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(0.05):
            samples.append(server.rss_kib())

    th = threading.Thread(target=sample)
    th.start()
    t0 = time.perf_counter()
    r = httpx.post(server.url + "/v1/subjects", content=body(), timeout=300,
                   headers={**server.headers, "Content-Type": f"multipart/form-data; boundary={boundary}",
                            "Content-Length": str(total)})
    seconds = time.perf_counter() - t0
    stop.set()
    th.join()
    return {"upload_mb": megabytes, "status": r.status_code, "problem": r.json().get("code"),
            "seconds": round(seconds, 2), "rss_before_mib": round(before_rss / 1024, 1),
            "rss_peak_during_mib": round(max(samples + [before_rss]) / 1024, 1),
            "rss_growth_mib": round((max(samples + [before_rss]) - before_rss) / 1024, 1),
            "vmhwm_before_mib": round(before_peak / 1024, 1), "vmhwm_after_mib": round(server.rss_peak_kib() / 1024, 1)}


def _write_wav(path: Path, audio: np.ndarray) -> None:
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes())


def _wait_job(server: Server, job_id: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = httpx.get(f"{server.url}/v1/jobs/{job_id}", headers=server.headers, timeout=10).json()
        if job["status"] in ("succeeded", "failed", "canceled"):
            return job
        time.sleep(0.2)
    raise RuntimeError(f"job {job_id} did not finish in {timeout} s")


def enroll(server: Server, video: Path, preset: str, timeout: float) -> tuple[dict, float]:
    t0 = time.perf_counter()
    with open(video, "rb") as f:
        r = httpx.post(server.url + "/v1/subjects", headers=server.headers, timeout=120,
                       data={"name": video.stem, "preset": preset}, files={"video": (video.name, f, "video/mp4")})
    r.raise_for_status()
    job = _wait_job(server, r.json()["job"]["id"], timeout)
    return job, time.perf_counter() - t0


def bench_animate(server: Server, subject_id: str, work: Path, repeats: int, models: str = "all") -> dict:
    """10 s of speech -> finished NPZ, ``repeats`` times after one warm-up; ``models``: the request's field."""
    from psfa.audio.decode import load_audio

    audio = load_audio(SHARED / "audio" / "a_en_jfk.flac")[: 10 * 16000]
    wav = work / "speech10.wav"
    _write_wav(wav, audio)
    times, statuses, ran = [], [], set()
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        with open(wav, "rb") as f:
            r = httpx.post(server.url + "/v1/animations", headers={**server.headers, "Prefer": "wait=60"}, timeout=90,
                           data={"subject_id": subject_id, "outputs": "npz", "models": models},
                           files={"audio": ("s.wav", f)})
        job = r.json()
        if job["status"] not in ("succeeded", "failed"):
            job = _wait_job(server, job["id"], 120)
        npz = httpx.get(server.url + job["urls"]["artifacts"]["npz"], headers=server.headers, timeout=30)
        elapsed = time.perf_counter() - t0
        statuses.append(job["status"])
        ran.add((job.get("output") or {}).get("models"))
        if i > 0:  # the first request warms the worker (imports, model load)
            times.append(elapsed)
        else:
            warmup = elapsed
        assert npz.status_code == 200
    return {"audio_seconds": 10.0, "repeats": repeats, "warmup_s": round(warmup, 3),
            "p50_s": round(statistics.median(times), 3), "max_s": round(max(times), 3),
            "min_s": round(min(times), 3), "statuses": sorted(set(statuses)), "models_requested": models,
            "models_ran": sorted(m for m in ran if m is not None)}


def run(out_dir: Path, quick: bool) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict = {"quick": quick, "cpus": os.cpu_count(), "cpu_model": cpu_model(),
                     "machine_note": "2 cores shared with other engineers",
                     "loadavg_start": [round(x, 2) for x in os.getloadavg()]}
    root = Path(tempfile.mkdtemp(prefix="psfa-bench-"))
    try:
        (root / "api").mkdir()
        api = Server(root / "api", worker=False)
        try:
            results["get_job"] = bench_get_job(api, root / "api", 400 if quick else 4000, 4)
            results["upload_memory"] = bench_upload_memory(api, 20 if quick else 100)
        finally:
            api.stop()
        if (SHARED / "videos" / "v_tedlieu_01.mp4").is_file():
            (root / "stack").mkdir()
            stack = Server(root / "stack", worker=True)
            try:
                stack.wait_worker()
                job, secs = enroll(stack, SHARED / "videos" / "v_tedlieu_01.mp4", "tiny", 900)
                results["enroll_tiny"] = {"status": job["status"], "seconds": round(secs, 1),
                                          "error": job["error"]}
                if job["status"] == "succeeded":
                    results["animate_10s"] = bench_animate(stack, job["subject_id"], root, 3 if quick else 7)
                if not quick:
                    job, secs = enroll(stack, SHARED / "videos" / "v_tedlieu_01.mp4", "fast", 1800)
                    results["enroll_fast_60s_video"] = {"status": job["status"], "seconds": round(secs, 1),
                                                        "error": job["error"],
                                                        "metrics": (job["output"] or {}).get("metrics")}
                    if job["status"] == "succeeded":  # the shipped base's featurizer (the tiny preset's is logmel)
                        results["animate_10s_fast"] = bench_animate(stack, job["subject_id"], root, 7)
                        results["animate_10s_fast_first"] = bench_animate(stack, job["subject_id"], root, 7, "first")
            finally:
                stack.stop()
        else:
            results["animate_10s"] = {"skipped": f"no shared data at {SHARED}"}
    finally:
        shutil.rmtree(root, ignore_errors=True)
    results["loadavg_end"] = [round(x, 2) for x in os.getloadavg()]
    (out_dir / "service.json").write_text(json.dumps(results, indent=2))
    return results


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if "--latency" in argv:  # the latency suite of issue 19 (service/bench_latency.py), its own options
        from service import bench_latency

        bench_latency.main([a for a in argv if a != "--latency"])
        return
    p = argparse.ArgumentParser(prog="python -m service.bench",
                                epilog="--latency: the latency suite instead (python -m service.bench --latency "
                                       "OUT --help: service/bench_latency.py)")
    p.add_argument("out_dir", type=Path)
    p.add_argument("--quick", action="store_true")
    a = p.parse_args(argv)
    logging.basicConfig(level="INFO")
    json.dump(run(a.out_dir, a.quick), sys.stdout, indent=2)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
