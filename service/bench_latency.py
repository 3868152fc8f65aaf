"""Service latency (issue 19): ``python -m service.bench --latency OUT [--quick] [--baseline-ref REF]``,
also ``psfa bench speed --topics service-latency`` (this tree only).

Runs the real service as ``make up`` does (``python -m service``: uvicorn, the embedded supervised
worker, SQLite, the filesystem broker, local storage; default settings, ``PSFA_LOG_LEVEL=INFO``) on a
fresh data dir with a tenant key and one ready subject whose style version is the shipped base
checkpoint (rows and files only: no enrollment, so its featurizer is the base's ``logmel+speechemb``).
With a baseline (``--baseline DIR``: a checkout, or ``--baseline-ref REF``: a temporary
``git worktree`` of REF, removed afterwards) both services run side by side and the phases alternate
between them, so both see the same machine load; the baseline runs with uvicorn as it was deployed
(``--baseline-plain-uvicorn``, the default: httptools and uvloop hidden from it).

Per tree, p50 / p99 of:

- ``GET /v1/jobs/{id}``: one keep-alive client, then 4 client processes (requests/s too), plain (200)
  and conditional (``If-None-Match``, 304 when unchanged);
- 10 s of audio -> finished NPZ: ``POST /v1/animations`` (multipart WAV, ``Prefer: wait=60``) and the
  download of the NPZ; the first request after start is reported on its own;
- the 1-minute load average around every phase.
"""

from __future__ import annotations

import argparse
import http.client
import json
import logging
import multiprocessing
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import wave
from pathlib import Path

import numpy as np

from service.bench_service import REPO, SHARED, Service, wait_all

log = logging.getLogger(__name__)


def _load() -> float:
    return round(os.getloadavg()[0], 2)


def _pct(values: list[float], q: float) -> float | None:
    return round(float(np.percentile(np.asarray(values), q)) * 1e3, 2) if values else None


def _wav_bytes(audio: np.ndarray) -> bytes:
    import io

    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes())
    return buf.getvalue()


def speech_10s() -> bytes:
    """10 s of speech as WAV: the JFK clip of the shared data, else a voiced synthetic signal."""
    clip = SHARED / "audio" / "a_en_jfk.flac"
    if clip.is_file():
        from psfa.audio.decode import load_audio

        return _wav_bytes(load_audio(clip)[: 10 * 16000])
    t = np.arange(10 * 16000) / 16000
    envelope = 0.5 + 0.5 * np.sin(2 * np.pi * 3.0 * t)
    return _wav_bytes((0.2 * envelope * np.sin(2 * np.pi * 140 * t)).astype(np.float32))


def animate_once(svc: Service, wav: bytes, client=None) -> tuple[float, str, str]:
    """(seconds, status, job id) of one POST /v1/animations (Prefer: wait=60) + the NPZ download, on
    ``client`` (an ``httpx.Client``; a new one, made before the clock starts, when None). Making an
    httpx client costs ~33 ms here (its TLS context), a cost of the client, not of the service: it
    was inside the timed span until the fifth session of 2026-12-16."""
    import httpx

    own = client is None
    c = httpx.Client(timeout=120) if own else client
    t0 = time.perf_counter()
    try:
        r = c.post(svc.url + "/v1/animations", headers={**svc.headers, "Prefer": "wait=60"},
                   data={"subject_id": "sub_latency", "outputs": "npz"}, files={"audio": ("speech.wav", wav, "audio/wav")})
        job = r.json()
        while job.get("status") in ("queued", "running"):
            time.sleep(0.05)
            job = c.get(f"{svc.url}/v1/jobs/{job['id']}", headers=svc.headers).json()
        if job.get("status") == "succeeded":
            c.get(svc.url + job["urls"]["artifacts"]["npz"], headers=svc.headers).raise_for_status()
        seconds = time.perf_counter() - t0
    finally:
        if own:
            c.close()
    return seconds, job.get("status", f"http {r.status_code}"), job.get("id", "")


def _noop(_i: int = 0) -> int:
    return os.getpid()


def _poll_client(port: int, path: str, headers: dict, n: int, conditional: bool):
    """One keep-alive client: ``n`` GETs of ``path``; (latencies, errors, first, last): ``first`` and
    ``last`` the monotonic clock (one clock for all processes on Linux) around the timed requests. With
    ``conditional`` it sends the ETag of its first answer (``If-None-Match``) and expects 304s."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    out: list[float] = []
    errors = 0
    send = dict(headers)
    first = None
    try:
        for i in range(n + 1):
            if i == 1:
                first = time.perf_counter()
            t = time.perf_counter()
            conn.request("GET", path, headers=send)
            r = conn.getresponse()
            r.read()
            elapsed = time.perf_counter() - t
            if i == 0:
                if conditional and r.getheader("etag"):
                    send["If-None-Match"] = r.getheader("etag")
                continue
            expected = (304, 200) if conditional else (200,)
            errors += r.status not in expected
            out.append(elapsed)
    finally:
        conn.close()
    return out, errors, first, time.perf_counter()


def bench_polls(svc: Service, job_id: str, requests: int, clients: int) -> dict:
    """``GET /v1/jobs/{id}``: one client, then ``clients`` processes; plain and conditional."""
    path = f"/v1/jobs/{job_id}"
    out: dict = {}
    for conditional in (False, True):
        tag = "conditional" if conditional else "plain"
        load0 = _load()
        single, err1, _, _ = _poll_client(svc.port, path, svc.headers, requests // 2, conditional)
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(clients) as pool:
            pool.map(_noop, range(clients))  # the processes are up and have imported this module
            results = pool.starmap(_poll_client, [(svc.port, path, svc.headers, requests // clients, conditional)] * clients)
        wall = max(r[3] for r in results) - min(r[2] for r in results)
        lat = [x for r in results for x in r[0]]
        out[tag] = {"sequential": {"requests": len(single), "rps": round(len(single) / sum(single), 1),
                                   "p50_ms": _pct(single, 50), "p99_ms": _pct(single, 99)},
                    "concurrent": {"clients": clients, "requests": len(lat), "rps": round(len(lat) / wall, 1),
                                   "p50_ms": _pct(lat, 50), "p99_ms": _pct(lat, 99)},
                    "errors": err1 + sum(r[1] for r in results), "load": [load0, _load()]}
    return out


def bench_animate(svc: Service, wav: bytes, repeats: int) -> dict:
    import httpx

    times, statuses = [], []
    load0 = _load()
    with httpx.Client(timeout=120) as client:  # one keep-alive client, as an API client holds one
        for _ in range(repeats):
            seconds, status, _ = animate_once(svc, wav, client)
            times.append(seconds)
            statuses.append(status)
    return {"repeats": repeats, "p50_s": round(statistics.median(times), 3),
            "p99_s": round(float(np.percentile(times, 99)), 3), "min_s": round(min(times), 3),
            "max_s": round(max(times), 3), "statuses": sorted(set(statuses)),
            "errors": sum(s != "succeeded" for s in statuses), "load": [load0, _load()],
            "times_s": [round(t, 4) for t in times]}


def _ratio(before, after) -> float | None:
    return round(before / after, 2) if before and after else None


def compare(results: dict) -> dict:
    """Per measured service (``after``, ``after-<variant>``): before / after for each headline figure
    (> 1: faster now; requests/s: after / before). Empty without a baseline."""
    b = results.get("before")
    if not b:
        return {}
    return {name: _compare(b, a) for name, a in results.items()
            if (name == "after" or name.startswith("after-")) and isinstance(a, dict) and "polls" in a}


def _compare(b: dict, a: dict) -> dict:
    out = {}
    for tag in ("plain", "conditional"):
        for mode in ("sequential", "concurrent"):
            pb, pa = b["polls"][tag][mode], a["polls"][tag][mode]
            out[f"get_{tag}_{mode}_rps_x"] = _ratio(pa["rps"], pb["rps"])
            out[f"get_{tag}_{mode}_p50_x"] = _ratio(pb["p50_ms"], pa["p50_ms"])
            out[f"get_{tag}_{mode}_p99_x"] = _ratio(pb["p99_ms"], pa["p99_ms"])
    out["animate_10s_p50_x"] = _ratio(b["animate"]["p50_s"], a["animate"]["p50_s"])
    out["animate_10s_p99_x"] = _ratio(b["animate"]["p99_s"], a["animate"]["p99_s"])
    out["first_request_x"] = _ratio(b["first_request_s"], a["first_request_s"])
    return out


def run(out_dir: Path, quick: bool = False, baseline: Path | None = None, baseline_ref: str | None = None,
        plain_baseline: bool = True, rounds: int | None = None, env: dict | None = None,
        variants: dict[str, dict] | None = None) -> dict:
    """The latency suite (see the module docstring); writes ``OUT/service-latency.json``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    root = Path(tempfile.mkdtemp(prefix="psfa-latency-"))
    made_worktree = None
    if baseline is None and baseline_ref:
        made_worktree = root / "baseline-tree"
        subprocess.run(["git", "-C", str(REPO), "worktree", "add", "--detach", str(made_worktree), baseline_ref],
                       check=True, capture_output=True)
        baseline = made_worktree
    services = [Service("after", REPO, root / "after", env=dict(env or {}))]
    for name, extra in (variants or {}).items():  # this tree with other settings, e.g. api-workers-2
        services.append(Service(f"after-{name}", REPO, root / f"after-{name}", env={**(env or {}), **extra}))
    if baseline is not None:
        services.insert(0, Service("before", Path(baseline), root / "before", hide_fast_uvicorn=plain_baseline))
    rounds = rounds or (1 if quick else 2)
    requests, repeats = (400, 4) if quick else (4000, 10)
    wav = speech_10s()
    results: dict = {"quick": quick, "cpus": os.cpu_count(), "loadavg_start": list(os.getloadavg()),
                     "rounds": rounds, "baseline": str(baseline) if baseline else None,
                     "baseline_ref": baseline_ref, "baseline_plain_uvicorn": plain_baseline if baseline else None,
                     "env": dict(env or {}), "variants": variants or {}}
    try:
        for svc in services:
            svc.start()
        for name, (ready, warm) in wait_all(services).items():
            results.setdefault(name, {}).update({"ready_s": ready, "warm_s": warm})
        for svc in services:  # "first request after start": once ready (and warm, where it says so)
            r = results[svc.name]
            seconds, status, job_id = animate_once(svc, wav)
            r.update({"first_request_s": round(seconds, 3), "first_request_status": status,
                      "poll_job_id": job_id, "health": svc.health()})
        per: dict[str, dict[str, list]] = {svc.name: {"polls": [], "animate": []} for svc in services}
        for _ in range(rounds):  # alternate the trees phase by phase: both see the same load
            for svc in services:
                per[svc.name]["polls"].append(bench_polls(svc, results[svc.name]["poll_job_id"],
                                                          requests // rounds, 4))
            for svc in services:
                per[svc.name]["animate"].append(bench_animate(svc, wav, max(2, repeats // rounds)))
        for svc in services:
            results[svc.name]["polls"] = _merge_polls(per[svc.name]["polls"])
            results[svc.name]["animate"] = _merge_animate(per[svc.name]["animate"])
            results[svc.name]["rounds"] = per[svc.name]
    finally:
        for svc in services:
            try:
                svc.stop()
            except Exception:  # stop the others too
                log.warning("could not stop %s", svc.name, exc_info=True)
        for svc in services:
            if (svc.work / "service.log").is_file():
                shutil.copy(svc.work / "service.log", out_dir / f"service-{svc.name}.log")
        if made_worktree is not None:
            subprocess.run(["git", "-C", str(REPO), "worktree", "remove", "--force", str(made_worktree)],
                           capture_output=True)
        shutil.rmtree(root, ignore_errors=True)
    results["loadavg_end"] = list(os.getloadavg())
    results["ratios"] = compare(results)
    (out_dir / "service-latency.json").write_text(json.dumps(results, indent=2, default=str))
    return results


def _merge_polls(rounds: list[dict]) -> dict:
    """Per kind and mode: the median of the rounds' figures, the errors summed."""
    out: dict = {}
    for tag in rounds[0]:
        out[tag] = {"errors": sum(r[tag]["errors"] for r in rounds),
                    "load": [x for r in rounds for x in r[tag]["load"]]}
        for mode in ("sequential", "concurrent"):
            figures = [r[tag][mode] for r in rounds]
            out[tag][mode] = {k: (round(statistics.median(f[k] for f in figures), 2) if k not in ("requests", "clients")
                                  else sum(f[k] for f in figures) if k == "requests" else figures[0][k])
                              for k in figures[0]}
    return out


def _merge_animate(rounds: list[dict]) -> dict:
    """p50 / p99 over the requests of all rounds."""
    times = [t for r in rounds for t in r["times_s"]]
    return {"repeats": len(times), "p50_s": round(statistics.median(times), 3),
            "p99_s": round(float(np.percentile(times, 99)), 3), "min_s": min(r["min_s"] for r in rounds),
            "max_s": max(r["max_s"] for r in rounds), "errors": sum(r["errors"] for r in rounds),
            "statuses": sorted({s for r in rounds for s in r["statuses"]}),
            "load": [x for r in rounds for x in r["load"]]}


def markdown(results: dict) -> str:
    """The table of docs/benchmarks/service.md for one run."""
    names = [n for n in ("before", "after") if n in results] + sorted(
        k for k in results if k.startswith("after-") and isinstance(results[k], dict))
    rows = [("GET job, 1 client: req/s", lambda r: r["polls"]["plain"]["sequential"]["rps"]),
            ("GET job, 1 client: p50 / p99 ms", lambda r: _pair(r["polls"]["plain"]["sequential"])),
            ("GET job, 4 clients: req/s", lambda r: r["polls"]["plain"]["concurrent"]["rps"]),
            ("GET job, 4 clients: p50 / p99 ms", lambda r: _pair(r["polls"]["plain"]["concurrent"])),
            ("GET job + If-None-Match, 4 clients: req/s", lambda r: r["polls"]["conditional"]["concurrent"]["rps"]),
            ("GET job + If-None-Match, 4 clients: p50 / p99 ms", lambda r: _pair(r["polls"]["conditional"]["concurrent"])),
            ("GET errors", lambda r: r["polls"]["plain"]["errors"] + r["polls"]["conditional"]["errors"]),
            ("10 s audio -> NPZ: p50 / p99 s", lambda r: f"{r['animate']['p50_s']} / {r['animate']['p99_s']}"),
            ("10 s audio -> NPZ: errors", lambda r: r["animate"]["errors"]),
            ("first request after start (s)", lambda r: r["first_request_s"]),
            ("start -> ready / warm (s)", lambda r: f"{r['ready_s']} / {r['warm_s']}")]
    lines = ["| | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, get in rows:
        lines.append(f"| {label} | " + " | ".join(str(get(results[n])) for n in names) + " |")
    return "\n".join(lines) + "\n"


def _pair(f: dict) -> str:
    return f"{f['p50_ms']} / {f['p99_ms']}"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m service.bench --latency")
    p.add_argument("out_dir", type=Path)
    p.add_argument("--quick", action="store_true")
    p.add_argument("--baseline", type=Path, default=None, help="a checkout of the code to compare with")
    p.add_argument("--baseline-ref", default=None, help="a git ref to compare with (a temporary worktree)")
    p.add_argument("--baseline-fast-uvicorn", action="store_true",
                   help="let the baseline use httptools / uvloop too (default: plain uvicorn, as it was deployed)")
    p.add_argument("--rounds", type=int, default=None)
    p.add_argument("--env", action="append", default=[], metavar="PSFA_X=V",
                   help="a setting of the measured (not the baseline) service, e.g. PSFA_API_WORKERS=2")
    p.add_argument("--variant", action="append", default=[], metavar="NAME:PSFA_X=V[,PSFA_Y=W]",
                   help="also run this tree with these settings side by side, e.g. workers2:PSFA_API_WORKERS=2")
    a = p.parse_args(argv)
    logging.basicConfig(level="INFO")
    logging.getLogger("httpx").setLevel(logging.WARNING)
    env = dict(item.split("=", 1) for item in a.env)
    variants = {name: dict(kv.split("=", 1) for kv in settings.split(","))
                for name, settings in (v.split(":", 1) for v in a.variant)}
    results = run(a.out_dir, a.quick, a.baseline, a.baseline_ref, not a.baseline_fast_uvicorn, a.rounds, env,
                  variants)
    (a.out_dir / "service-latency.md").write_text(markdown(results))
    sys.stdout.write(markdown(results) + json.dumps(results.get("ratios"), indent=2) + "\n")


if __name__ == "__main__":
    main()
