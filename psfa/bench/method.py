"""Method benchmark: parameter counts, training throughput, network real-time factor, the wall time of
a ``fast`` enrollment, and the style-swap error against exact ground truth on held-out synthetic
sentences for the full model vs ``naive-style-encoder`` and ``no-two-pass``.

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
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from psfa.audio.features import get_featurizer
from psfa.audio.transcript import normalise_transcript
from psfa.audio.windows import audio_windows
from psfa.bench import metrics as M
from psfa.bench.machine import describe, peak_matmul_flops
from psfa.bench.method_report import method_markdown
from psfa.bench.report import write_markdown, write_results
from psfa.bench.train_setup import endless_batches, step_setup
from psfa.data.articulation import rig_for
from psfa.data.corpus import Corpus
from psfa.data.features import corpus_features
from psfa.data.sentences import SENTENCES
from psfa.data.synth import corpus_subjects, make_corpus, random_subject, render_sentence, restyle
from psfa.inference.generate import generate
from psfa.inference.style import extract_style
from psfa.models import build_model
from psfa.pipeline import default_base_model, enroll
from psfa.topology import get_topology
from psfa.tracking.recording import Recording
from psfa.training.checkpoint import load_checkpoint
from psfa.training.loop import train
from psfa.training.presets import apply_ablation, get_preset
from psfa.training.step import train_step

log = logging.getLogger(__name__)


def _load_after() -> dict:
    """The load average at the end of a run (as :func:`psfa.bench.speed.run_speed` records it)."""
    return {"load_average_1m": describe()["load_average_1m"]}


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


def _split_corpus(src, train_dir: Path, test_ids: set[str]):
    train = Corpus.create(train_dir, src.topology)
    for info in src.infos:
        if info.id not in test_ids:
            train.add(src.load(info.id))
    if (src.root / "meta.json").is_file():
        shutil.copy(src.root / "meta.json", train_dir / "meta.json")
    return train


def held_out_split(corpus, per_subject: int) -> set[str]:
    """Hold out, per subject, ``per_subject`` sentences that at least one other subject also says in training."""
    texts: dict[str, set[str]] = {}
    for info in corpus.infos:
        texts.setdefault(normalise_transcript(info.transcript), set()).add(info.subject)
    test: set[str] = set()
    for subject in corpus.subjects:
        clips = sorted(corpus.clips_of(subject), key=lambda c: c.id)
        chosen = [c for c in clips if len(texts[normalise_transcript(c.transcript)]) == 1][:per_subject]
        for c in clips[::-1]:
            if len(chosen) >= per_subject:
                break
            if c not in chosen:
                chosen.append(c)
        test |= {c.id for c in chosen}
    return test


def swap_errors(checkpoint: Path, corpus, train_corpus, test_ids: set[str]) -> dict:
    """Mean vertex error (mm) of style swaps on held-out clips against the generator's exact restyling."""
    ck = load_checkpoint(checkpoint)
    model = ck.model
    feat = get_featurizer(ck.featurizer)
    profiles = corpus_subjects(corpus)
    lips, face = ck.topology.regions["lips"], ck.topology.regions["face"]
    styles = {}
    for s in train_corpus.subjects:
        longest = max(train_corpus.clips_of(s), key=lambda c: c.frames)
        styles[s] = extract_style(model, train_corpus.load(longest.id).displacements)
    rows: dict[str, list[float]] = {"swap_audio": [], "swap_audio_lips": [], "swap_content": [], "self_audio": []}
    h = model.history
    for cid in sorted(test_ids):
        clip = corpus.load(cid)
        win = audio_windows(corpus_features(corpus, cid, feat), clip.num_frames, feat.silence)
        motion = torch.as_tensor(clip.displacements)
        with torch.no_grad():
            content = model.decomposition.content(motion[None])
            content = torch.cat([content[:, :1].expand(1, h, -1), content], dim=1)
        for q in train_corpus.subjects:
            gt = restyle(clip, profiles[q].style)
            pred = generate(model, win, styles[q], feat.silence)
            if q == clip.subject:
                rows["self_audio"].append(M.avd(pred, gt, face))
                continue
            rows["swap_audio"].append(M.avd(pred, gt, face))
            rows["swap_audio_lips"].append(M.avd(pred, gt, lips))
            with torch.no_grad():
                pc = model.decomposition.decode(content, torch.as_tensor(styles[q])[None])[0].numpy()
            rows["swap_content"].append(M.avd(pc, gt, face))
    # how far apart the styles are: error of predicting the other style by the clip itself
    ref: dict[str, list[float]] = {"unchanged_clip": [], "unchanged_clip_lips": [], "zero_motion": [], "zero_motion_lips": []}
    for cid in sorted(test_ids):
        clip = corpus.load(cid)
        for q in train_corpus.subjects:
            if q != clip.subject:
                gt = restyle(clip, profiles[q].style)
                still = np.zeros_like(gt)
                ref["unchanged_clip"].append(M.avd(clip.displacements, gt, face))
                ref["unchanged_clip_lips"].append(M.avd(clip.displacements, gt, lips))
                ref["zero_motion"].append(M.avd(still, gt, face))
                ref["zero_motion_lips"].append(M.avd(still, gt, lips))
    out = {k + "_mm": round(float(np.mean(v)), 4) for k, v in rows.items() if v}
    out.update({f"reference_{k}_mm": round(float(np.mean(v)), 4) for k, v in ref.items()})
    out["pairs"] = len(rows["swap_audio"])
    return out


def style_swap_benchmark(work: Path, quick: bool, variants=("full", "naive-style-encoder", "no-two-pass"),
                         steps: int | None = None, preset: str = "base", corpus_size: tuple[int, int] | None = None,
                         seeds: tuple[int, ...] = (0,)) -> dict:
    """Style-swap error against exact ground truth for each variant, trained once per seed.

    With several seeds every variant's figures are the mean over seeds; ``<figure>_per_seed`` lists
    the swap errors per seed and ``seeds_full_better`` counts the seeds where ``full`` beat the variant.
    """
    subjects, sentences = corpus_size or ((4, 8) if quick else (5, 10))
    root = work / f"swap-corpus-{subjects}x{sentences}"
    if not (root / "index.json").is_file():
        shutil.rmtree(root, ignore_errors=True)
        make_corpus(root, subjects=subjects, sentences=sentences, seed=1)
    corpus = Corpus(root)
    test_ids = held_out_split(corpus, 2)
    train_dir = work / "swap-train"
    shutil.rmtree(train_dir, ignore_errors=True)
    train_corpus = _split_corpus(corpus, train_dir, test_ids)
    steps = steps or (120 if quick else 400)
    base = replace(get_preset(preset), epochs=10_000, max_steps=steps, batch_pairs=4, name="bench", init="scratch")
    seeds = tuple(seeds) or (0,)
    out = {"protocol": {"subjects": subjects, "sentences_per_subject": sentences, "held_out_clips": len(test_ids),
                        "train_clips": len(train_corpus), "steps": steps, "batch_windows": 2 * base.batch_pairs,
                        "network": f"preset {preset!r} architecture, trained from scratch",
                        "seed": ", ".join(map(str, seeds)), "seeds": list(seeds), "lr": base.lr}}
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    for seed in seeds:
        for v in variants:
            cfg = replace(base if v == "full" else apply_ablation(base, v), seed=seed)
            t = time.perf_counter()
            res = train(cfg, [train_corpus], work / f"swap-{v}-{seed}", device="cpu")
            runs[v].append({"train_seconds": round(time.perf_counter() - t, 1),
                            "final_loss": res.metrics.get("loss_total"),
                            **swap_errors(work / f"swap-{v}-{seed}", corpus, train_corpus, test_ids)})
            log.info("swap %s seed %s: %s", v, seed, runs[v][-1])
    for v, rs in runs.items():
        out[v] = _mean_over_seeds(rs)
        if v != "full" and "full" in runs:
            out[v]["seeds_full_better"] = sum(f["swap_audio_mm"] < r["swap_audio_mm"] for f, r in zip(runs["full"], rs))
    return out


def _mean_over_seeds(runs: list[dict]) -> dict:
    out: dict = {}
    for key in runs[0]:
        vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
        if len(vals) == len(runs):
            out[key] = round(float(np.mean(vals)), 1 if key == "train_seconds" else 4)
    if len(runs) > 1:
        for key in ("swap_audio_mm", "swap_audio_lips_mm"):
            out[f"{key}_per_seed"] = [r[key] for r in runs]
            out[f"{key}_sd"] = round(float(np.std([r[key] for r in runs], ddof=1)), 4)
    return out


def run_swap(out_dir: Path, work: Path, seeds: tuple[int, ...], steps: int, preset: str,
             variants: tuple[str, ...] = ("full", "naive-style-encoder", "no-two-pass")) -> dict:
    """``psfa bench swap``: the style-swap comparison over several seeds, into results.json + report.md.

    Not a seeds loop of :func:`psfa.bench.synthetic.run_synthetic`: that protocol's style-mixing error
    pools frames over its own random held-out split, styles and training budget, while this one holds
    out sentences other subjects say in training, takes each style from the longest training clip and
    averages per clip pair, so the two report different quantities (see docs/benchmarks/swap).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"machine": describe(), "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                               f"style_swap_{steps:04d}_steps": style_swap_benchmark(Path(work), False, variants, steps, preset,
                                                                      seeds=seeds)}
    results["seconds"] = round(time.perf_counter() - t0, 1)
    results["machine_after"] = _load_after()
    write_results(out_dir / "results.json", results)
    write_markdown(out_dir / "report.md", method_markdown(results))
    return results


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
    results["machine_after"] = _load_after()
    write_results(out_dir / "method.json", results)
    write_markdown(out_dir / "method.md", method_markdown(results))
    return results
