"""Quality protocol on a generated corpus: the paper's tables with exact style-swap ground truth.

Per subject, ``heldout`` sentences are never trained on. On them the benchmark measures, for every
variant: AVD-L / AVD-F of audio-driven animation in the subject's own style; the style-swap error of
the decomposition network (content of subject q's held-out clip + style of p, against the exact
rendering of that clip in p's style); the paper's Figure 12 style-mixing test (audio of q driven
with p's style code, against the exact ground truth in p's style, and the share of clips that lie
nearer p's style than the speaker's own); style identification by nearest style code; and the
bilabial closure of the lips on the exact /p b m/ timings of the generator.
"""

from __future__ import annotations

import logging
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.bench import metrics as M
from psfa.bench.config import SyntheticQualityConfig
from psfa.bench.variants import TrainedVariant, audio_driven, clip_windows, motion_swap, style_code_of, train_variant
from psfa.data.corpus import Corpus
from psfa.data.synth import SynthConfig, corpus_subjects, restyle, synthesize_corpus
from psfa.progress import Progress
from psfa.topology import get_topology

log = logging.getLogger(__name__)

#: espeak-ng phoneme names of the bilabials (the generator's exact timings).
ESPEAK_BILABIALS = ("p", "b", "m")


@dataclass
class SyntheticSplit:
    full: Corpus
    train: Corpus
    heldout: Corpus
    subjects: list[str]
    profiles: dict = field(default_factory=dict)


def make_split(cfg: SyntheticQualityConfig, work_dir: Path) -> SyntheticSplit:
    """Generate (or reuse) the corpus and split it into training and held-out corpora."""
    work_dir = Path(work_dir)
    tag = f"synth-{cfg.subjects}x{cfg.sentences}-seed{cfg.corpus_seed}"
    root = work_dir / tag
    if (root / "index.json").is_file():
        full = Corpus(root)
    else:
        full = synthesize_corpus(root, SynthConfig(subjects=cfg.subjects, sentences=cfg.sentences,
                                                   seed=cfg.corpus_seed))
    subjects = full.subjects
    rng = np.random.default_rng([cfg.corpus_seed, 9])
    held_ids: set[str] = set()
    for s in subjects:
        infos = sorted(full.clips_of(s), key=lambda c: c.id)
        pick = rng.choice(len(infos), size=min(cfg.heldout, max(0, len(infos) - 1)), replace=False)
        held_ids.update(infos[int(i)].id for i in pick)
    split_root = work_dir / f"{tag}-split{cfg.heldout}"
    train, held = _sub_corpus(full, split_root / "train", lambda c: c.id not in held_ids), \
        _sub_corpus(full, split_root / "heldout", lambda c: c.id in held_ids)
    return SyntheticSplit(full, train, held, subjects, corpus_subjects(full))


def _sub_corpus(full: Corpus, root: Path, keep) -> Corpus:
    wanted = {c.id for c in full.infos if keep(c)}
    if (root / "index.json").is_file():
        existing = Corpus(root)
        if {c.id for c in existing.infos} == wanted:
            return existing
        shutil.rmtree(root)
    corpus = Corpus.create(root, full.topology)
    corpus.add_many([full.load(i) for i in sorted(wanted)])
    return corpus


def bilabial_spans(clip, fps: float = 25.0) -> list[tuple[int, int]]:
    """Frame spans of the generator's exact /p b m/ phonemes."""
    spans = []
    for name, a, b in clip.meta.get("phonemes", []):
        if name in ESPEAK_BILABIALS:
            lo = int(np.floor(float(a) * fps))
            hi = max(lo + 1, int(np.ceil(float(b) * fps)))
            spans.append((min(lo, clip.num_frames - 1), min(hi, clip.num_frames)))
    return spans


def evaluate_variant(variant: TrainedVariant, split: SyntheticSplit, topology) -> dict:
    """Every synthetic metric of one trained variant (see the module docstring)."""
    feat = variant.featurizer()
    held = split.heldout
    clips = {i.id: held.load(i.id) for i in held.infos}
    windows = {cid: clip_windows(held, cid, feat, c.num_frames) for cid, c in clips.items()}
    own: list = []
    per_subject: dict[str, list] = {}
    pred_gaps, gt_gaps, spans, curves = [], [], [], {}
    for cid, clip in clips.items():
        pred = audio_driven(variant, clip.subject, windows[cid], feat.silence)
        err = M.region_errors(pred, clip.displacements, topology)
        own.append(err)
        per_subject.setdefault(clip.subject, []).append(err)
        ident = clip.identity if clip.identity is not None else topology.template
        pg, gg = M.lip_gap(pred, ident, topology), M.lip_gap(clip.displacements, ident, topology)
        pred_gaps.append(pg)
        gt_gaps.append(gg)
        spans.append(bilabial_spans(clip))
        curves[cid] = {"pred": pg.round(3).tolist(), "gt": gg.round(3).tolist(), "spans": spans[-1]}
    thr = M.closure_threshold(gt_gaps, spans)
    closure = M.closure_metrics(pred_gaps, gt_gaps, spans, thr.threshold_mm)
    # style swap (decomposition path) and style mixing (audio path, Figure 12)
    swap, mix_target, mix_source, nearer = [], [], [], []
    for cid, clip in clips.items():
        for p in split.subjects:
            if p == clip.subject:
                continue
            gt_p = restyle(clip, split.profiles[p].style)
            style_p = variant.style_for(p)
            if style_p is not None:
                out = motion_swap(variant, clip.displacements, style_p)
                if out is not None:
                    swap.append(M.region_errors(out, gt_p, topology))
            pred = audio_driven(variant, p, windows[cid], feat.silence)
            e_t = M.region_errors(pred, gt_p, topology)
            e_s = M.region_errors(pred, clip.displacements, topology)
            mix_target.append(e_t)
            mix_source.append(e_s)
            nearer.append(e_t.avd_l < e_s.avd_l)
    # style identification by nearest code
    codes, labels = [], []
    for clip in clips.values():
        code = style_code_of(variant, clip.displacements)
        if code is not None:
            codes.append(code)
            labels.append(clip.subject)
    refs = {k: v for k, v in variant.styles.items() if k in split.subjects}
    acc = M.nearest_style_accuracy(np.stack(codes), labels, refs) if codes else float("nan")
    pooled = M.pooled(own)
    return {
        "avd_l_mm": pooled.avd_l, "avd_f_mm": pooled.avd_f, "frames": pooled.frames,
        "per_subject": {s: M.pooled(v).to_dict() for s, v in sorted(per_subject.items())},
        "swap": M.pooled(swap).to_dict() if swap else None,
        "mixing": {"target": M.pooled(mix_target).to_dict() if mix_target else None,
                   "source": M.pooled(mix_source).to_dict() if mix_source else None,
                   "nearer_target_fraction": float(np.mean(nearer)) if nearer else float("nan"),
                   "pairs": len(nearer)},
        "style_id_accuracy": acc, "style_id_clips": len(codes),
        "closure": closure.to_dict(), "closure_threshold": thr.to_dict(),
        "style_codes": {"clips": [c.round(5).tolist() for c in codes], "labels": labels,
                        "references": {k: np.asarray(v).round(5).tolist() for k, v in refs.items()}},
        "lip_gap_curves": dict(list(curves.items())[:2]),
    }


def run_synthetic(cfg: SyntheticQualityConfig, work_dir: Path, progress: Progress | None = None) -> dict:
    """Generate, split, train every variant, evaluate. Returns the ``synthetic`` part of results.json."""
    report = progress or (lambda stage, fraction: None)
    t0 = time.perf_counter()
    report("corpus", 0.0)
    split = make_split(cfg, Path(work_dir))
    topology = get_topology(split.full.topology)
    report("corpus", 1.0)
    results: dict = {}
    for k, name in enumerate(cfg.variants):
        report(f"train {name}", k / len(cfg.variants))
        variant = train_variant(name, cfg.budget, [split.train], split.subjects, Path(work_dir) / "models" / name)
        report(f"evaluate {name}", (k + 0.7) / len(cfg.variants))
        results[name] = {"train": variant.train, **evaluate_variant(variant, split, topology)}
        log.info("%s: AVD-L %.3f mm, AVD-F %.3f mm", name, results[name]["avd_l_mm"], results[name]["avd_f_mm"])
    report("evaluate", 1.0)
    return {
        "config": cfg.to_dict(),
        "corpus": {"subjects": split.subjects, "train_clips": len(split.train), "heldout_clips": len(split.heldout),
                   "train_minutes": round(split.train.minutes, 3), "heldout_minutes": round(split.heldout.minutes, 3),
                   "topology": split.full.topology},
        "variants": results,
        "seconds": round(time.perf_counter() - t0, 1),
    }
