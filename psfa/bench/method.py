"""Method benchmark: parameter counts, training throughput, network real-time factor, the wall time of
a ``fast`` enrollment, and (part ``swap``) the style-swap error of :mod:`psfa.bench.swap`.

``run(out_dir, quick)`` writes ``method.json`` (strict JSON, :func:`psfa.bench.report.write_results`) and
``method.md`` (:mod:`psfa.bench.method_report`) into ``out_dir`` and returns the dict.
Every figure is measured when it runs (medians of repeated timings); the machine and its load are
recorded with them.
"""

from __future__ import annotations

import logging
import shutil
import statistics
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from psfa.bench.machine import describe, load_after, peak_matmul_flops
from psfa.bench.method_report import method_markdown
from psfa.bench.report import write_markdown, write_results
from psfa.bench.swap import style_swap_benchmark
from psfa.bench.train_setup import endless_batches, step_setup
from psfa.data.articulation import rig_for
from psfa.data.sentences import SENTENCES
from psfa.data.synth import make_corpus, random_subject, render_sentence
from psfa.inference.generate import generate
from psfa.models import build_model
from psfa.pipeline import default_base_model, enroll
from psfa.topology import get_topology
from psfa.tracking.recording import Recording
from psfa.training.presets import get_preset
from psfa.training.step import train_step

log = logging.getLogger(__name__)


def parameter_counts(topology) -> dict:
    out = {}
    for name in ("paper", "fast", "tiny"):
        m = build_model(get_preset(name).model, topology.template, topology.triangles)
        out[name] = {"total": sum(p.numel() for p in m.parameters()),
                     **{k: sum(p.numel() for p in mod.parameters()) if mod is not None else 0 for k, mod in
                        [("audio_encoder", m.audio_encoder),
                         ("content_encoder", m.decomposition.content_encoder),
                         ("style_encoder", m.decomposition.style_encoder),
                         ("decoder", m.decomposition.decoder)]}}
    return out


@torch.no_grad()
def inference_rtf(topology, seconds: float, repeats: int) -> dict:
    """Network time only (audio windows -> displacements), whole sequence, random weights."""
    frames = int(seconds * 25)
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {}
    for name in ("paper", "fast"):
        model = build_model(get_preset(name).model, topology.template, topology.triangles).eval()
        win = rng.standard_normal((frames, 16, model.config.audio.feature_dim)).astype(np.float32)
        style = np.zeros(model.config.decomposition.style_dim, np.float32)
        silence = np.zeros(model.config.audio.feature_dim, np.float32)
        generate(model, win[:50], style, silence)
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            generate(model, win, style, silence)
            times.append(time.perf_counter() - t)
        med = statistics.median(times)
        stream = []
        for _ in range(max(1, repeats // 2)):
            t = time.perf_counter()
            generate(model, win, style, silence, chunk=20)
            stream.append(time.perf_counter() - t)
        out[name] = {"audio_seconds": seconds, "median_s": round(med, 4), "rtf": round(seconds / med, 1),
                     "streaming_chunk20_rtf": round(seconds / statistics.median(stream), 1)}
    out["sgemm_gflops_now"] = round(peak_matmul_flops(1024, repeats=5) / 1e9, 2)
    return out


def train_throughput(corpus_dir: Path, steps: int) -> dict:
    """Windows per second of the joint two-pass training step (real sampler batches), each preset's
    network from scratch with the featurizer it reads (:func:`psfa.bench.train_setup.step_setup`)."""
    out = {}
    for name in ("paper", "fast"):
        setup = step_setup(corpus_dir, name)
        cfg = setup.config
        batches = endless_batches(setup.sampler)
        times = []
        for n in range(steps + 1):
            batch = next(batches)
            t = time.perf_counter()
            train_step(setup.model, batch, cfg, setup.optimizer, setup.lip_pairs)
            if n:  # the first step warms up
                times.append((time.perf_counter() - t, 2 * batch.motion_i.shape[0]))
        per = [w / s for s, w in times]
        out[name] = {"windows_per_second_median": round(statistics.median(per), 2), "steps": len(per),
                     "windows_per_step": int(times[0][1]), "window_frames": cfg.window + cfg.history}
    return out


def synthetic_recording(seconds: float, seed: int = 7):
    """A Recording of a new synthetic subject (not in any corpus) speaking about ``seconds`` of sentences."""
    rng = np.random.default_rng(seed)
    subject = random_subject("U01", rng, 5)
    rig = rig_for("mediapipe468")
    audio, motion, total = [], [], 0.0
    gap = 0.4
    k = len(SENTENCES) - 1
    while total < seconds:
        r = render_sentence(SENTENCES[k], subject, seed=k, rig=rig)
        k -= 1
        pad = int(gap * 25)
        audio += [r.audio, np.zeros(pad * 640, np.float32)]
        motion += [r.displacements, np.repeat(r.displacements[-1:], pad, axis=0)]
        total += r.displacements.shape[0] / 25 + gap
    disp = np.concatenate(motion).astype(np.float32)
    t = disp.shape[0]
    return Recording(audio=np.concatenate(audio), displacements=disp, identity=rig.template.astype(np.float32),
                     head_pose=np.repeat(np.eye(4, dtype=np.float32)[None], t, 0),
                     confidence=np.ones(t, np.float32), transcript="", topology="mediapipe468",
                     source="synthetic-U01.mp4"), subject


def fast_enroll_time(work: Path, seconds: float, base_model: Path) -> dict:
    rec, _ = synthetic_recording(seconds)
    stages: dict[str, float] = {}
    t0 = time.perf_counter()

    def progress(stage: str, fraction: float) -> None:
        stages.setdefault(stage, round(time.perf_counter() - t0, 2))

    res = enroll(rec, work / "enroll", preset="fast", base_model=base_model, progress=progress)
    wall = time.perf_counter() - t0
    return {"subject_seconds": round(rec.seconds, 1), "wall_seconds": round(wall, 1), "stage_start_s": stages,
            "steps": res.metrics.get("steps"), "windows_per_second": res.metrics.get("windows_per_second"),
            "avd_l_mm_train_clips": res.metrics.get("avd_l_mm_train_clips")}


def run(out_dir: Path, quick: bool, parts: tuple[str, ...] = ("params", "rtf", "throughput", "fast"),
        work: Path | None = None) -> dict:
    """Run the method benchmark; ``quick`` shrinks every part (CI). Writes method.json + method.md.

    The ``swap`` part (a quality comparison, minutes of training per variant) is not in the default
    speed run; ``psfa bench swap`` runs it over several seeds.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    work = Path(work) if work else out_dir / ".method-work"
    work.mkdir(parents=True, exist_ok=True)
    topo = get_topology()
    results: dict = {"quick": quick, "machine": describe(), "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
    if "params" in parts:
        results["parameters"] = parameter_counts(topo)
    if "rtf" in parts:
        results["inference"] = inference_rtf(topo, 20.0 if quick else 60.0, 3 if quick else 7)
    if "throughput" in parts:
        cdir = work / "throughput-corpus"
        if not (cdir / "index.json").is_file():
            shutil.rmtree(cdir, ignore_errors=True)
            make_corpus(cdir, subjects=3, sentences=6, seed=0)
        results["training"] = train_throughput(cdir, 3 if quick else 8)
    if "fast" in parts:
        results["fast_enroll"] = fast_enroll_time(work, 20.0 if quick else 60.0, default_base_model())
    if "swap" in parts:
        results["style_swap"] = style_swap_benchmark(work, quick)
    results["machine_after"] = load_after()
    write_results(out_dir / "method.json", results)
    write_markdown(out_dir / "method.md", method_markdown(results))
    return results
