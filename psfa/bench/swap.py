"""``psfa bench swap``: the style-swap error against exact ground truth on held-out synthetic sentences,
for the full model vs ``naive-style-encoder`` and ``no-two-pass``, trained once per seed.

Not a seeds loop of :func:`psfa.bench.synthetic.run_synthetic`: that protocol's style-mixing error pools
frames over its own random held-out split, styles and training budget, while this one holds out
sentences other subjects say in training, takes each style from the longest training clip and averages
per clip pair, so the two report different quantities (see docs/benchmarks/swap).
"""

from __future__ import annotations

import logging
import shutil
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
from psfa.bench.machine import describe, load_after
from psfa.bench.method_report import method_markdown
from psfa.bench.report import write_markdown, write_results
from psfa.data.corpus import Corpus
from psfa.data.features import corpus_features
from psfa.data.synth import corpus_subjects, make_corpus, restyle
from psfa.inference.generate import generate
from psfa.inference.style import extract_style
from psfa.training.checkpoint import load_checkpoint
from psfa.training.loop import train
from psfa.training.presets import apply_ablation, get_preset

log = logging.getLogger(__name__)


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
        win = audio_windows(corpus_features(corpus, cid, feat), clip.num_frames, feat.silence,
                            width=model.config.audio.window)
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
    """``psfa bench swap``: the style-swap comparison over several seeds, into results.json + report.md."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"machine": describe(), "started": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
                               f"style_swap_{steps:04d}_steps": style_swap_benchmark(Path(work), False, variants, steps, preset,
                                                                      seeds=seeds)}
    results["seconds"] = round(time.perf_counter() - t0, 1)
    results["machine_after"] = load_after()
    write_results(out_dir / "results.json", results)
    write_markdown(out_dir / "report.md", method_markdown(results))
    return results
