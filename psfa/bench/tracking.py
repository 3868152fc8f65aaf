"""Tracking benchmark: speed and peak memory by input size, jitter, smoothing trade-off, lip sync.

``run(out_dir, quick)`` writes ``tracking.json`` into ``out_dir`` and returns the figures (see
docs/benchmarks/tracking.md). Real clips come from ``../shared/data`` (``PSFA_SHARED_DATA``); without
them only the synthetic parts run. Every speed run is a fresh process (peak RSS is per run), timed
around :func:`psfa.tracking.track` only (imports and the topology build excluded).
"""

from __future__ import annotations

import json
import logging
import multiprocessing as mp
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from psfa.bench.config import bench_clips
from psfa.bench.machine import describe
from psfa.topology import get_topology
from psfa.tracking import TrackConfig, track
from psfa.tracking.quality import lip_speech_sync
from psfa.tracking.smoothing import PRESETS, closure_lift_mm, jitter_mm, smooth_motion
from psfa.tracking.synthetic import warped_astronaut

log = logging.getLogger(__name__)


def shared_data_dir() -> Path | None:
    root = Path(os.environ.get("PSFA_SHARED_DATA", Path(__file__).resolve().parents[2].parent / "shared" / "data"))
    return root if (root / "MANIFEST.tsv").is_file() else None


def peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM). Unlike ``ru_maxrss`` it restarts at ``exec``, so a
    spawned child does not report its parent's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024.0
    import resource  # Unix only, and only where /proc is missing

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _timed_track(path: str, config_kw: dict, queue) -> None:
    """Child process: track once and report wall and CPU seconds, frames and peak RSS."""
    get_topology()
    base_rss = peak_rss_mb()
    cpu0 = time.process_time()
    t0 = time.perf_counter()
    rec = track(path, config=TrackConfig(**config_kw))
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    q = rec.quality
    queue.put({"wall_s": wall, "cpu_s": cpu, "source_frames": q["source_frames"], "timings": q["timings_s"],
               "peak_rss_mb": peak_rss_mb(), "rss_before_mb": base_rss,
               "jitter_stable_mm": q["jitter_stable_mm"], "tracked_fraction": q["tracked_fraction"],
               "resolution": q["resolution"]})


def measure_speed(path: Path, repeats: int, **config_kw) -> dict:
    """Median frames/s (wall and per CPU-second) and peak RSS of ``repeats`` fresh-process runs."""
    ctx = mp.get_context("spawn")
    runs = []
    for _ in range(repeats):
        queue = ctx.Queue()
        proc = ctx.Process(target=_timed_track, args=(str(path), config_kw, queue))
        proc.start()
        result = queue.get(timeout=900)
        proc.join()
        runs.append(result)
    frames = runs[0]["source_frames"]
    wall = statistics.median(r["wall_s"] for r in runs)
    cpu = statistics.median(r["cpu_s"] for r in runs)
    return {
        "video": path.name, "resolution": runs[0]["resolution"], "frames": frames, "repeats": repeats,
        "fps_wall": round(frames / wall, 1), "fps_per_cpu_second": round(frames / cpu, 1),
        "ms_per_frame_wall": round(1000 * wall / frames, 2),
        "landmarks_s": round(statistics.median(r["timings"]["landmarks"] for r in runs), 2),
        "wall_s": round(wall, 2), "peak_rss_mb": round(max(r["peak_rss_mb"] for r in runs), 1),
        "rss_after_imports_mb": round(max(r["rss_before_mb"] for r in runs), 1),
        "tracked_fraction": runs[0]["tracked_fraction"], "jitter_stable_mm": runs[0]["jitter_stable_mm"],
        "two_minute_video_s": round(120 * 25 / (frames / wall), 1),
    }


def _write_video(path: Path, frames: np.ndarray, seconds: float) -> Path:
    import av

    rng = np.random.default_rng(0)
    with av.open(str(path), "w") as out:
        vs = out.add_stream("libx264", rate=25)
        vs.width, vs.height, vs.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        vs.options = {"crf": "12", "preset": "veryfast"}
        a = out.add_stream("aac", rate=16000)
        a.layout = "mono"
        for im in frames:
            for pkt in vs.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(im), format="rgb24")):
                out.mux(pkt)
        for pkt in vs.encode(None):
            out.mux(pkt)
        pcm = (0.1 * rng.standard_normal(int(seconds * 16000)) * 32767).astype(np.int16)
        fr = av.AudioFrame.from_ndarray(pcm[None], format="s16", layout="mono")
        fr.sample_rate = 16000
        for pkt in list(a.encode(fr)) + list(a.encode(None)):
            out.mux(pkt)
    return path


def still_jitter(work: Path, frames: int) -> dict:
    """A still photo repeated: every displacement is noise. With and without warm-up and smoothing."""
    seq = warped_astronaut(num_frames=frames, still=True)
    path = _write_video(work / "still.mp4", seq.frames, frames / 25.0)
    topo = get_topology()
    out = {}
    configs: dict[str, dict[str, Any]] = {"default": {}, "no_smoothing": {"smoothing": "none"},
                                          "no_warmup_no_smoothing": {"smoothing": "none", "warmup_passes": 0}}
    for name, kw in configs.items():
        rec = track(path, config=TrackConfig(min_seconds=0.5, **kw))
        d = rec.displacements
        out[name] = {"jitter_stable_mm": round(jitter_mm(d, topo.regions["stable"]), 4),
                     "jitter_lips_mm": round(jitter_mm(d, topo.regions["lips"]), 4),
                     "rms_all_mm": round(float(np.sqrt((d**2).mean())), 4),
                     "max_abs_mm": round(float(np.abs(d).max()), 3)}
    return out


def warped_ground_truth(work: Path, frames: int) -> dict:
    """Known lip motion and head roll on a warped photo: recovery errors in mm and degrees."""
    seq = warped_astronaut(num_frames=frames)
    rec = track(_write_video(work / "warped.mp4", seq.frames, frames / 25.0), config=TrackConfig(min_seconds=0.5))
    topo = get_topology()
    t = rec.num_frames
    a = np.radians(seq.angle_deg[:t])[:, None]
    dx, dy = seq.displacement_px[:t, :, 0] * seq.mm_per_px, -seq.displacement_px[:t, :, 1] * seq.mm_per_px
    exp = np.stack([np.cos(a) * dx - np.sin(a) * dy, np.sin(a) * dx + np.cos(a) * dy], axis=-1)
    pose = rec.head_pose[:, :3, :3].astype(np.float64)
    cam = np.einsum("tij,tnj->tni", pose, rec.displacements.astype(np.float64))[..., :2]
    err = np.linalg.norm(cam - exp, axis=-1)
    lower = topo.landmarks["lower_lip_inner"]
    rot = pose / np.cbrt(np.linalg.det(pose))[:, None, None]
    rel = np.einsum("tij,kj->tik", rot, rot[0])
    roll = np.degrees(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]))
    return {"frames": t, "max_lip_motion_mm": round(float(np.linalg.norm(exp, axis=-1).max()), 2),
            "lip_error_mean_mm": round(float(err[:, topo.regions["lips"]].mean()), 3),
            "lip_error_p95_mm": round(float(np.percentile(err[:, topo.regions["lips"]], 95)), 3),
            "face_error_mean_mm": round(float(err[:, topo.regions["face"]].mean()), 3),
            "lower_lip_amplitude_ratio": round(float(cam[:, lower, 1].min() / exp[:, lower, 1].min()), 3),
            "stable_rms_mm": round(float(np.sqrt((rec.displacements[:, topo.regions["stable"]] ** 2).mean())), 3),
            "roll_error_max_deg": round(float(np.abs(roll - (seq.angle_deg[:t] - seq.angle_deg[0])).max()), 3)}


def smoothing_tradeoff(video: Path, end_s: float) -> dict:
    """Per preset: jitter of stable and lip vertices and the lift of lip closures (vs no smoothing)."""
    topo = get_topology()
    rec = track(video, config=TrackConfig(min_seconds=1.0, smoothing="none", end_s=end_s))
    raw = rec.displacements
    raw_gap = topo.lip_gap(rec.identity[None] + raw)
    out = {}
    for name, cfg in PRESETS.items():
        sm = smooth_motion(raw, topo.regions["lips"], cfg)
        gap = topo.lip_gap(rec.identity[None] + sm)
        lift = closure_lift_mm(raw_gap, gap)
        out[name] = {"lip_window": cfg.lip_window, "face_window": cfg.face_window,
                     "jitter_stable_mm": round(jitter_mm(sm, topo.regions["stable"]), 4),
                     "jitter_lips_mm": round(jitter_mm(sm, topo.regions["lips"]), 4),
                     "closures": lift["closures"], "closure_lift_mean_mm": round(lift["mean_lift_mm"], 3),
                     "closure_lift_p90_mm": round(lift["p90_lift_mm"], 3),
                     "gap_p95_change_mm": round(float(np.percentile(gap, 95) - np.percentile(raw_gap, 95)), 3)}
    return {"video": video.name, "seconds": rec.seconds, "presets": out}


def lip_sync_table(videos: list[Path], end_s: float) -> list[dict]:
    """Lip activity vs speech envelope per clip, with a circular-shift null (no true relation)."""
    topo = get_topology()
    rng = np.random.default_rng(0)
    rows = []
    for v in videos:
        rec = track(v, config=TrackConfig(min_seconds=1.0, end_s=end_s))
        gap = topo.lip_gap(rec.vertices())
        sync = lip_speech_sync(gap, rec.audio)
        n = len(rec.audio)
        shifts = rng.integers(int(0.1 * n), int(0.9 * n), 40)
        null = [lip_speech_sync(gap, np.roll(rec.audio, int(s)))["correlation"] for s in shifts]
        rows.append({"video": v.name, "seconds": round(rec.seconds, 1), **sync,
                     "null_p95": round(float(np.percentile(null, 95)), 3), "null_max": round(float(max(null)), 3)})
    return rows


def run(out_dir: Path, quick: bool = False) -> dict:
    """Run the tracking benchmark; writes ``out_dir/tracking.json`` and returns the figures."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict = {"machine": describe(), "quick": quick}
    repeats = 1 if quick else 3
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        work = Path(tmp)
        result["still_jitter"] = still_jitter(work, 30 if quick else 75)
        result["warped_ground_truth"] = warped_ground_truth(work, 30 if quick else 75)
        data = shared_data_dir()
        if data is None:
            log.warning("../shared/data not found: real-clip benchmarks skipped")
        else:
            v, names = data / "videos", bench_clips("tracking")
            end = 10.0 if quick else 20.0
            small, big = v / names["speed_256px"], v / names["speed_1080p"]
            speed = [
                measure_speed(small, repeats, min_seconds=1.0, end_s=end),
                measure_speed(v / names["speed_portrait"], repeats, min_seconds=1.0),
                measure_speed(big, repeats, min_seconds=1.0, end_s=end),
            ]
            if not quick:
                speed.append({**measure_speed(small, repeats, min_seconds=1.0, end_s=end,
                                              face_check_interval_s=0.0), "variant": "max_num_faces=2 every frame"})
                speed.append({**measure_speed(big, repeats, min_seconds=1.0, end_s=end,
                                              max_long_side=960), "variant": "downscaled to 960 px"})
            result["speed"] = speed
            result["smoothing"] = smoothing_tradeoff(v / names["smoothing"], 30.0 if quick else 60.0)
            clips = names["lip_sync"]
            result["lip_sync"] = lip_sync_table([v / c for c in (clips[:2] if quick else clips)], 60.0)
    (out_dir / "tracking.json").write_text(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":  # python -m psfa.bench.tracking OUT_DIR [--quick]
    import sys

    logging.basicConfig(level=logging.INFO)
    print(json.dumps(run(Path(sys.argv[1]), quick="--quick" in sys.argv), indent=1))
