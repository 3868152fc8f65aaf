"""Streaming benchmark (issue 18): ``python -m service.bench_stream OUT [--streams 1,2,4,8] [--seconds 10]``.

Runs the real service as ``make up`` does (:class:`service.bench_service.Service`: ``python -m
service`` on a fresh data dir, one ready subject on the shipped base checkpoint) and streams real speech
(the JFK clip of ../shared/data, else a voiced synthetic signal) through ``WS /v1/stream`` with
:func:`psfa.streaming.client.stream_audio` (this process; asyncio, light):

- ``N`` concurrent real-time streams (20 ms chunks at the audio's pace, as microphones) for each N:
  client-side latency from sending the chunk that completes a frame to the frame's arrival (p50, p99),
  the share of frames later than their playback time + look-ahead + 100 ms (falling behind),
  frames/s per stream, and the server's own figures (its end summaries);
- one stream as fast as flow control allows, float32, against the whole-file animation of the same
  audio (max abs difference, mm), with the whole-file gain and with the running gain;
- the CPU cost of one stream's steps in this process (:func:`step_cpu`: thread CPU ms per second of
  streamed audio, 20 ms chunks, the median of several runs) for several ``step_frames`` and both
  precisions, a figure that a loaded machine disturbs less than the latencies;
- the 1-minute load average around each phase (the machine is shared).

Writes ``OUT/streaming.json``; the numbers go to docs/benchmarks/streaming.md by hand.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from service.bench_service import SHARED, Service

log = logging.getLogger(__name__)
REPO = Path(__file__).resolve().parents[1]


def _speech(seconds: float) -> np.ndarray:
    from psfa.audio.decode import load_audio

    clip = SHARED / "audio" / "a_en_jfk.flac"
    if clip.is_file():
        audio = load_audio(clip)[: int(seconds * 16000)]
    else:
        t = np.arange(int(seconds * 16000)) / 16000
        audio = (0.2 * (0.5 + 0.5 * np.sin(2 * np.pi * 3.0 * t)) * np.sin(2 * np.pi * 140 * t)).astype(np.float32)
    return (np.round(audio * 32767) / 32767).astype(np.float32)


def concurrent_realtime(url: str, key: str, audio: np.ndarray, n: int) -> dict:
    from psfa.streaming.client import stream_audio

    async def many():
        return await asyncio.gather(*[stream_audio(url, key, audio, "sub_latency", realtime=True)
                                      for _ in range(n)])

    load0 = os.getloadavg()[0]
    results = asyncio.run(many())
    lat = np.concatenate([r.latencies_ms for r in results])
    frames = sum(len(r.frames) for r in results)
    late = sum(r.late_frames for r in results)
    server = [r.end.get("summary", {}) for r in results]
    return {"streams": n, "audio_seconds": round(audio.size / 16000, 2),
            "latency_ms": {"p50": round(float(np.percentile(lat, 50)), 1),
                           "p99": round(float(np.percentile(lat, 99)), 1), "max": round(float(lat.max()), 1)},
            "late_frames_share": round(late / max(1, frames), 4),
            "frames_per_s_per_stream": round(float(np.mean([len(r.frames) / r.wall_s for r in results])), 2),
            "server_latency_p50_ms": round(float(np.median([s.get("latency_ms", {}).get("p50", np.nan)
                                                            for s in server])), 1),
            "server_latency_p99_ms": round(float(np.max([s.get("latency_ms", {}).get("p99", np.nan)
                                                         for s in server])), 1),
            "load_avg_1m": [round(load0, 2), round(os.getloadavg()[0], 2)]}


def equality(url: str, key: str, audio: np.ndarray) -> dict:
    from psfa.audio.decode import normalise_loudness
    from psfa.pipeline import animate, default_base_model
    from psfa.streaming.client import stream_audio

    whole = animate(audio, default_base_model(), np.zeros(32, np.float32), precision="fp32").displacements
    gain_db = float(20 * np.log10(np.abs(normalise_loudness(audio)).max() / np.abs(audio).max()))
    out = {"motion_max_abs_mm": round(float(np.abs(whole).max()), 3)}
    for name, gain in (("fixed_gain", gain_db), ("running_gain", None)):
        r = asyncio.run(stream_audio(url, key, audio, "sub_latency", dtype="float32", gain_db=gain))
        out[f"max_abs_diff_mm_{name}"] = round(float(np.abs(r.frames - whole).max()), 4)
        out[f"fast_{name}_wall_s"] = round(r.wall_s, 2)
        out["lookahead_ms"] = r.start["lookahead_ms"]
    return out


def step_cpu(audio: np.ndarray, runs: int = 5) -> list[dict]:
    """Thread CPU ms per second of audio of one stream's steps (featurize, decode) fed 20 ms chunks, in
    this process with one torch thread, for ``step_frames`` 1, 2, 4 and the precisions ``fp32`` / ``bf16``
    (median of ``runs``)."""
    import torch

    from psfa.audio.features import get_featurizer
    from psfa.pipeline import default_base_model
    from psfa.training.checkpoint import load_checkpoint
    from psfa.training.device import torch_threads
    from service.streaming.engine import Loaded
    from service.streaming.features import stream_parts
    from service.streaming.session import StreamSession

    ck = load_checkpoint(default_base_model())
    feat = get_featurizer(ck.featurizer)
    style = np.zeros(ck.model.config.decomposition.style_dim, np.float32) if ck.model.decomposition.has_style else None
    loaded = Loaded(ck, feat, stream_parts(ck.featurizer), style)
    seconds = audio.size / 16000

    def once(precision: str, frames: int) -> tuple[float, float]:
        session = StreamSession(loaded, style, None, precision, frames)
        feat_s = total_s = 0.0
        for i in range(0, audio.size, 320):
            session.push(audio[i:i + 320])
            if session.pending:
                c0 = time.thread_time()
                with session.lock:
                    got = session.windows.step()
                c1 = time.thread_time()
                session.decoder.push(got.windows)
                feat_s += c1 - c0
                total_s += time.thread_time() - c0
        return 1000 * feat_s / seconds, 1000 * total_s / seconds

    configs = [("fp32", 1), ("fp32", 2), ("fp32", 4), ("bf16", 1), ("bf16", 4)]
    got: dict = {c: [] for c in configs}
    with torch_threads(1), torch.no_grad():
        for _ in range(runs):
            for c in configs:
                got[c].append(once(*c))
    return [{"precision": p, "step_frames": f,
             "featurize_ms_per_audio_s": round(float(np.median([g[0] for g in got[(p, f)]])), 1),
             "total_ms_per_audio_s": round(float(np.median([g[1] for g in got[(p, f)]])), 1)}
            for p, f in configs]


def run(out_dir: Path, streams: list[int], seconds: float) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    audio = _speech(seconds)
    with tempfile.TemporaryDirectory(prefix="psfa-bench-stream-") as tmp:
        svc = Service("tree", REPO, Path(tmp))
        svc.start()
        try:
            svc.wait_ready()
            svc.wait_warm()
            from psfa.streaming.client import stream_audio

            asyncio.run(stream_audio(svc.url, svc.key, audio[:32000], "sub_latency"))  # loads the stream parts
            results: dict[str, Any] = {"machine": {"cpus": os.cpu_count(), "load_avg_1m_start": round(os.getloadavg()[0], 2)},
                       "equality": equality(svc.url, svc.key, audio), "realtime": []}
            load0 = os.getloadavg()[0]
            results["step_cpu"] = {"runs": step_cpu(audio), "load_avg_1m": [round(load0, 2),
                                                                              round(os.getloadavg()[0], 2)]}
            for n in streams:
                log.info("%d concurrent real-time streams", n)
                results["realtime"].append(concurrent_realtime(svc.url, svc.key, audio, n))
                time.sleep(1.0)
        finally:
            svc.stop()
    (out_dir / "streaming.json").write_text(json.dumps(results, indent=1))
    return results


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--streams", default="1,2,4,8,12")
    p.add_argument("--seconds", type=float, default=10.0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    res = run(args.out, [int(x) for x in args.streams.split(",")], args.seconds)
    logging.getLogger(__name__).info("%s", json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
