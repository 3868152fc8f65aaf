"""Output benchmark: render + encode speed, GLB export time, file sizes per format, PCA error.

``run(out_dir, quick)`` renders and exports a synthetic 10 s animation on the default topology
(syllable-like jaw opening plus smooth small per-vertex motion, so the sequence is not low-rank)
and returns the figures; ``markdown(result)`` formats them for docs/benchmarks/outputs.md.
Timings are medians over repeats (the machine may be shared).
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import time
from pathlib import Path

import numpy as np

from psfa.audio.frames import FPS
from psfa.bench.machine import describe, markdown_header
from psfa.export import write
from psfa.export.animation import Animation
from psfa.export.morph import morph_basis
from psfa.export.synthetic import jaw_open, syllable_openings, tone
from psfa.render.encoder import Mp4Writer
from psfa.render.gl import select_egl
from psfa.render.scene import FaceRenderer, RenderConfig
from psfa.render.software import SoftwareFaceRenderer
from psfa.render.video import VideoConfig, render_mp4
from psfa.topology import get_topology

log = logging.getLogger(__name__)

SECONDS = 10.0


def synthetic_animation(seconds: float = SECONDS, seed: int = 0):  # -> Animation
    """Jaw syllables + temporally smooth 0.3 mm per-vertex motion + a tone, on ``mediapipe468``."""
    from scipy.ndimage import gaussian_filter1d

    topo = get_topology()
    frames = int(round(seconds * FPS))
    rng = np.random.default_rng(seed)
    wobble = gaussian_filter1d(rng.normal(0.0, 1.0, (frames, topo.num_vertices, 3)), sigma=3.0, axis=0)
    wobble *= 0.3 / max(float(wobble.std()), 1e-9)
    disp = jaw_open(topo, syllable_openings(frames, max_mm=12.0, seed=seed)) + wobble.astype(np.float32)
    return Animation.from_topology(disp, topo, audio=tone(seconds), sample_rate=16000, fps=FPS)


def _cpu_seconds() -> float:
    """User + system time of this process and its waited-for children (ffmpeg)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _measure(fn, repeats: int) -> tuple[float, float]:
    """Median wall seconds and median CPU seconds (all cores, incl. ffmpeg) of ``fn()``."""
    walls, cpus = [], []
    for _ in range(repeats):
        c0, t0 = _cpu_seconds(), time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(_cpu_seconds() - c0)
    return statistics.median(walls), statistics.median(cpus)


def _median_time(fn, repeats: int) -> float:
    return _measure(fn, repeats)[0]


def _pyrender_rebuild_fps(anim, frames: int) -> float:
    """Baseline: pyrender's own forward pass with a new ``pyrender.Mesh`` per frame (read colour + depth)."""
    select_egl()
    import pyrender
    import trimesh

    scene = pyrender.Scene(bg_color=[0.14, 0.15, 0.17, 1.0], ambient_light=[0.3] * 3)
    pose = np.eye(4)
    pose[2, 3] = 450.0
    scene.add(pyrender.PerspectiveCamera(yfov=np.radians(22.0), znear=50.0, zfar=1500.0), pose=pose)
    scene.add(pyrender.DirectionalLight(intensity=3.0), pose=np.eye(4))
    r = pyrender.OffscreenRenderer(512, 512)
    node = None
    try:
        t0 = time.perf_counter()
        for t in range(frames):
            mesh = pyrender.Mesh.from_trimesh(trimesh.Trimesh(anim.vertices(t), anim.triangles, process=False))
            if node is not None:
                scene.remove_node(node)
            node = scene.add(mesh)
            r.render(scene)
        return frames / (time.perf_counter() - t0)
    finally:
        r.delete()


def run(out_dir: Path, quick: bool = False) -> dict:
    """Measure and write ``outputs.json`` (and the sample files) into ``out_dir``. Returns the figures."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    repeats = 1 if quick else 3
    anim = synthetic_animation(4.0 if quick else SECONDS)
    t_frames = anim.num_frames
    result: dict = {"machine": describe(), "seconds": anim.seconds, "frames": t_frames, "size": 512, "quick": quick}

    # --- rendering
    speed: dict = {}
    for mode in ("shaded", "wireframe", "side_by_side"):
        gt = anim.displacements * 0.8 if mode == "side_by_side" else None
        dt, cpu = _measure(lambda: render_mp4(anim, out_dir / f"{mode}.mp4", mode=mode, size=512, ground_truth=gt),  # noqa: B023 - called within this iteration
                           repeats)
        speed[f"render_encode_{mode}_fps"] = round(t_frames / dt, 1)
        speed[f"render_encode_{mode}_cpu_ms_per_frame"] = round(1000 * cpu / t_frames, 1)
    msaa = VideoConfig(render=RenderConfig(antialias="msaa"))
    dt, cpu = _measure(lambda: render_mp4(anim, out_dir / "shaded_msaa.mp4", size=512, config=msaa), repeats)
    speed["render_encode_shaded_msaa4_fps"] = round(t_frames / dt, 1)
    speed["render_encode_shaded_msaa4_cpu_ms_per_frame"] = round(1000 * cpu / t_frames, 1)
    with FaceRenderer(anim.identity, anim.triangles, RenderConfig(size=512)) as r:
        verts = anim.vertices()
        dt = _median_time(lambda: [r.shaded(v) for v in verts], repeats)  # frames are dropped at once
        speed["render_only_shaded_fps"] = round(t_frames / dt, 1)
        last = [r.shaded(v) for v in verts]  # kept for the encode-only measurement
    sw = SoftwareFaceRenderer(anim.identity, anim.triangles, RenderConfig(size=512))
    n_sw = min(t_frames, 25)
    speed["software_fallback_render_only_fps"] = round(n_sw / _median_time(lambda: [sw.shaded(v) for v in verts[:n_sw]], 1), 1)
    for aa in ("none", "msaa"):
        with FaceRenderer(anim.identity, anim.triangles, RenderConfig(size=512, antialias=aa)) as r:
            dt = _median_time(lambda: [r.shaded(v) for v in verts], repeats)
            speed[f"render_only_shaded_antialias_{aa}_fps"] = round(t_frames / dt, 1)

    def encode_only() -> None:
        with Mp4Writer(out_dir / "encode_only.mp4", 512, 512, anim.fps, anim.audio, anim.sample_rate,
                       num_frames=t_frames) as w:
            for f in last:
                w.write(f)

    speed["encode_only_fps"] = round(t_frames / _median_time(encode_only, repeats), 1)
    last.clear()
    speed["pyrender_rebuild_per_frame_fps"] = round(_pyrender_rebuild_fps(anim, min(t_frames, 100)), 1)
    result["render"] = speed

    # --- exports
    sizes: dict = {"mp4_shaded": (out_dir / "shaded.mp4").stat().st_size,
                   "mp4_side_by_side": (out_dir / "side_by_side.mp4").stat().st_size}
    times: dict = {}
    for fmt, name in (("npz", "anim.npz"), ("obj", "anim_obj.zip"), ("ply", "anim_ply.zip"), ("glb", "anim.glb")):
        paths: list[Path] = []
        dt = _median_time(lambda: paths.__setitem__(slice(None), write(anim, fmt, out_dir / name)), repeats + 2)  # noqa: B023 - called within this iteration
        times[f"{fmt}_s"] = round(dt, 4)
        sizes[fmt] = paths[0].stat().st_size
        if fmt == "glb" and len(paths) > 1:
            sizes["glb_audio_wav"] = paths[1].stat().st_size
    result["export_seconds"] = times
    result["sizes_bytes"] = sizes

    # --- PCA truncation error of the GLB morph targets
    pca = {}
    for k in (10, 20, 50):
        b = morph_basis(anim.displacements, k)
        pca[str(k)] = {"mean_mm": round(b.error_mean, 4), "max_mm": round(b.error_max, 4),
                       "explained": round(b.explained, 6)}
    result["pca_error"] = pca
    (out_dir / "outputs.json").write_text(json.dumps(result, indent=1))
    log.info("outputs benchmark: %s", json.dumps(result))
    return result


def markdown(result: dict) -> str:
    """The figures as Markdown tables."""
    r, s, e = result["render"], result["sizes_bytes"], result["export_seconds"]
    lines = [markdown_header(result["machine"]), "",
             f"Sequence: synthetic, {result['seconds']:.0f} s = {result['frames']} frames at 25 fps, "
             "mediapipe468 (468 vertices, 852 triangles), panels 512x512.", "",
             "| render + encode, median (fps = frames/s wall clock; cpu_ms = CPU time per frame, all "
             "threads and ffmpeg) | value |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in r.items()]
    lines += ["", "| format (10 s) | size | write time (s) |", "|---|---|---|"]
    for fmt in ("npz", "obj", "ply", "glb"):
        lines.append(f"| {fmt} | {s[fmt] / 1e6:.2f} MB | {e[f'{fmt}_s']} |")
    if "glb_audio_wav" in s:
        lines.append(f"| glb audio (wav alongside) | {s['glb_audio_wav'] / 1e6:.2f} MB | |")
    lines.append(f"| mp4 shaded | {s['mp4_shaded'] / 1e6:.2f} MB | |")
    lines.append(f"| mp4 side by side | {s['mp4_side_by_side'] / 1e6:.2f} MB | |")
    lines += ["", "| GLB morph targets | mean error (mm) | max error (mm) | energy explained |", "|---|---|---|---|"]
    for k, v in result["pca_error"].items():
        lines.append(f"| {k} | {v['mean_mm']} | {v['max_mm']} | {v['explained']} |")
    return "\n".join(lines) + "\n"
