"""Method benchmark: parameter counts, training throughput, network real-time factor, the wall time of
a ``fast`` enrollment, and the style-swap error against exact ground truth on held-out synthetic
sentences for the full model vs ``naive-style-encoder`` and ``no-two-pass``.

``run(out_dir, quick)`` writes ``method.json`` and ``method.md`` into ``out_dir`` and returns the dict.
Every figure is measured when it runs (medians of repeated timings); the machine and its load are
recorded with them.
"""

from __future__ import annotations

import json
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
    (out_dir / "results.json").write_text(json.dumps(results, indent=1))
    write_report(results, out_dir / "report.md")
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
    (out_dir / "method.json").write_text(json.dumps(results, indent=1))
    write_report(results, out_dir / "method.md")
    return results


def _fmt(v, nd=3):
    return "-" if v is None else (f"{v:,}" if isinstance(v, int) else f"{v:.{nd}f}" if isinstance(v, float) else str(v))


def _cuda(machine: dict) -> bool:
    """Whether a GPU was there: :func:`psfa.bench.machine.describe`'s ``gpu``, or the ``cuda`` flag
    of results recorded before this suite used it."""
    return bool(machine["cuda"]) if "cuda" in machine else machine.get("gpu") is not None


def _load(machine: dict):
    """The load average recorded in ``machine`` (1 minute; 1/5/15 minutes in older results)."""
    return machine.get("load_average_1_5_15", machine.get("load_average_1m"))


def write_report(results: dict, path: Path) -> None:
    """Markdown summary of :func:`run`'s results (numbers only from ``results``)."""
    lines = ["# Method benchmark (psfa/bench/method.py)", ""]
    m, after = results.get("machine", {}), results.get("machine_after", {})
    lines += [f"Measured {results.get('started', '?')} on {m.get('cores', m.get('cpus'))} CPU cores, "
              f"torch {m.get('torch')}, {m.get('torch_threads')} torch thread(s), CUDA {'yes' if _cuda(m) else 'no'}; "
              f"load average at start {_load(m)} and at the end {_load(after)} (the machine is shared with "
              "other engineers' jobs: speed figures are medians and depend on that load).", ""]
    if "parameters" in results:
        lines += ["## Parameters", "", "| preset | total | E_A | E_C | E_S | D |", "|---|---|---|---|---|---|"]
        for k, p in results["parameters"].items():
            lines.append(f"| {k} | {_fmt(p['total'])} | {_fmt(p['audio_encoder'])} | {_fmt(p['content_encoder'])} | "
                         f"{_fmt(p['style_encoder'])} | {_fmt(p['decoder'])} |")
        lines.append("")
    if "inference" in results:
        lines += ["## Network inference on CPU (audio windows -> displacements, 25 fps)", "",
                  "| preset | audio s | median s | real-time factor | streaming (chunks of 20) |", "|---|---|---|---|---|"]
        for k, r in results["inference"].items():
            if isinstance(r, dict):
                lines.append(f"| {k} | {r['audio_seconds']} | {r['median_s']} | {r['rtf']}x | {r['streaming_chunk20_rtf']}x |")
        lines.append("")
        inf = results["inference"]
        if "sgemm_gflops_now" in inf:
            lines += [f"For scale: a 1024^3 float32 matmul ran at {inf['sgemm_gflops_now']} GFLOP/s with the same "
                      "thread count at the same time.", ""]
    if "training" in results:
        lines += ["## Training throughput (joint two-pass step, real sampler batches)", "",
                  "| preset | windows/s (median) | windows/step | frames/window | steps timed |", "|---|---|---|---|---|"]
        for k, r in results["training"].items():
            lines.append(f"| {k} | {r['windows_per_second_median']} | {r['windows_per_step']} | {r['window_frames']} | {r['steps']} |")
        lines.append("")
    if "fast_enroll" in results:
        r = results["fast_enroll"]
        lines += ["## `fast` enrollment of a new synthetic subject", "",
                  f"Subject audio {r['subject_seconds']} s; wall time {r['wall_seconds']} s (target under 300 s) "
                  f"for {r['steps']} fine-tuning steps at {r['windows_per_second']} windows/s; stage start times "
                  f"(s): {r['stage_start_s']}; audio-driven AVD-L on its own clips {_fmt(r['avd_l_mm_train_clips'])} mm.", ""]
    for key in sorted(k for k in results if k.startswith("style_swap")):
        s = results[key]
        p = s["protocol"]
        lines += [f"## Style swap against exact ground truth (synthetic corpus, held-out sentences; `{key}`)", "",
                  f"{p['subjects']} subjects x {p['sentences_per_subject']} sentences; {p['held_out_clips']} held-out clips "
                  f"(2 per subject, never seen in training), {p['train_clips']} training clips; every variant trained "
                  f"from scratch for {p['steps']} steps of {p['batch_windows']} windows ({p['network']}, seed(s) {p['seed']}; "
                  "with several seeds each figure is the mean over seeds ± the standard deviation between seeds). "
                  "For each held-out clip of subject p and each other subject q: the audio driven through the model "
                  "with q's style code (from q's longest training clip) against the generator's exact rendering of "
                  "that clip's timeline in q's style (`psfa.data.synth.restyle`). Mean per-vertex distance, mm.", "",
                  "| variant | swap, face (mm) | swap, lips (mm) | content-path swap, face | own style, face | final loss | train s | seeds where full is lower |",
                  "|---|---|---|---|---|---|---|---|"]
        for k, r in s.items():
            if k == "protocol":
                continue
            sd = f" ± {_fmt(r['swap_audio_mm_sd'], 4)}" if "swap_audio_mm_sd" in r else ""
            sd_l = f" ± {_fmt(r['swap_audio_lips_mm_sd'], 4)}" if "swap_audio_lips_mm_sd" in r else ""
            won = f"{r['seeds_full_better']} of {len(p.get('seeds', [0]))}" if "seeds_full_better" in r else "-"
            lines.append(f"| {k} | {_fmt(r.get('swap_audio_mm'), 4)}{sd} | {_fmt(r.get('swap_audio_lips_mm'), 4)}{sd_l} | "
                         f"{_fmt(r.get('swap_content_mm'), 4)} | {_fmt(r.get('self_audio_mm'), 4)} | "
                         f"{_fmt(r.get('final_loss'), 2)} | {r.get('train_seconds')} | {won} |")
        first: dict = next((r for k, r in s.items() if k != "protocol"), {})
        lines += ["", f"References: the clip left in its own style scores {_fmt(first.get('reference_unchanged_clip_mm'), 4)} mm "
                  f"(lips {_fmt(first.get('reference_unchanged_clip_lips_mm'), 4)}); predicting no motion at all scores "
                  f"{_fmt(first.get('reference_zero_motion_mm'), 4)} mm (lips {_fmt(first.get('reference_zero_motion_lips_mm'), 4)}).", ""]
    path.write_text("\n".join(lines) + "\n")
