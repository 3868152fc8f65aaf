"""Train the method and its ablations under one budget, and drive the trained models.

A :class:`TrainedVariant` hides the one difference between variants that matters for evaluation:
``baseline`` is one model per subject (no style code), every other variant is one shared model
with a style code per subject (from the style encoder, or the embedding row).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from psfa.audio.features import get_featurizer
from psfa.audio.windows import audio_windows
from psfa.bench.config import TrainBudget
from psfa.data.corpus import Corpus
from psfa.data.features import corpus_features
from psfa.inference.generate import generate
from psfa.inference.style import extract_style
from psfa.training.checkpoint import Checkpoint, load_checkpoint
from psfa.training.loop import train
from psfa.training.presets import TrainConfig, apply_ablation, get_preset

log = logging.getLogger(__name__)


def variant_config(variant: str, budget: TrainBudget, share: float = 1.0) -> TrainConfig:
    """The preset of ``budget`` with ``variant``'s switch, capped by the budget (times ``share``)."""
    cfg = get_preset(budget.preset)
    if variant != "full":
        cfg = apply_ablation(cfg, variant)
    overrides: dict = {"init": "scratch", "epochs": 100000, "decay_after": 100000,
                       "max_steps": max(1, int(round(budget.max_steps * share))),
                       "max_seconds": max(1.0, budget.max_seconds * share),
                       "batch_pairs": budget.batch_pairs, "seed": budget.seed}
    if budget.lr is not None:
        overrides["lr"] = budget.lr
    if budget.featurizer:
        overrides["featurizer"] = budget.featurizer
    return replace(cfg, name=f"bench-{variant}", **overrides)


@dataclass
class TrainedVariant:
    """One trained variant: its checkpoint(s), style codes per subject and training statistics."""

    name: str
    checkpoints: dict[str, Checkpoint]
    """subject -> Checkpoint (baseline), or ``{"*": Checkpoint}`` (one shared model)."""
    styles: dict[str, np.ndarray] = field(default_factory=dict)
    train: dict = field(default_factory=dict)

    @property
    def shared(self):
        return self.checkpoints.get("*")

    @property
    def per_subject(self) -> bool:
        return "*" not in self.checkpoints

    def checkpoint_for(self, subject: str):
        ck = self.shared or self.checkpoints.get(subject)
        if ck is None:
            raise KeyError(f"variant {self.name} has no model for subject {subject}")
        return ck

    def style_for(self, subject: str) -> np.ndarray | None:
        if self.per_subject:
            return None
        return self.styles.get(subject)

    @property
    def has_encoder(self) -> bool:
        ck = self.shared
        return ck is not None and ck.model.decomposition.style_encoder is not None

    def featurizer(self):
        ck = next(iter(self.checkpoints.values()))
        return get_featurizer(ck.featurizer)


def train_variant(variant: str, budget: TrainBudget, corpora: list[Corpus], subjects: list[str], out_dir: Path,
                  identity: np.ndarray | None = None, device: str = "auto") -> TrainedVariant:
    """Train ``variant`` on ``corpora``; ``baseline`` trains one model per subject in ``subjects``."""
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    if variant == "baseline":
        cks, stats = {}, []
        share = 1.0 / max(1, len(subjects))
        for subject in subjects:
            cfg = variant_config(variant, budget, share)
            own = [c for c in corpora if c.clips_of(subject)]
            res = train(cfg, own, out_dir / subject, subjects=[subject], identity=identity, device=device)
            cks[subject] = load_checkpoint(res.checkpoint_dir)
            stats.append(res)
        info: dict[str, Any] = {"models": len(stats), "steps": sum(r.steps for r in stats),
                                "seconds": round(sum(r.seconds for r in stats), 2),
                                "windows_per_second": round(float(np.mean([r.windows_per_second for r in stats])), 2),
                                "final_loss": float(np.mean([r.metrics.get("loss_total", np.nan) for r in stats]))}
        log.info("trained %s: %d models in %.0f s", variant, len(stats), time.perf_counter() - t0)
        return TrainedVariant(variant, cks, {}, info)
    cfg = variant_config(variant, budget)
    res = train(cfg, corpora, out_dir, identity=identity, device=device)
    ck = load_checkpoint(res.checkpoint_dir)
    styles = {k: np.asarray(v, np.float32) for k, v in ck.meta.get("styles", {}).items()}
    info = {"models": 1, "steps": res.steps, "seconds": round(res.seconds, 2),
            "windows_per_second": round(res.windows_per_second, 2),
            "final_loss": res.metrics.get("loss_total"), "parameters": ck.meta.get("parameters")}
    log.info("trained %s: %d steps in %.0f s", variant, res.steps, time.perf_counter() - t0)
    return TrainedVariant(variant, {"*": ck}, styles, info)


# Driving the models -----------------------------------------------------------------------------
def clip_windows(corpus: Corpus, clip_id: str, featurizer, num_frames: int) -> np.ndarray:
    return audio_windows(corpus_features(corpus, clip_id, featurizer), num_frames, featurizer.silence)


def audio_driven(variant: TrainedVariant, subject: str, windows: np.ndarray, silence: np.ndarray) -> np.ndarray:
    """Audio windows ``(T, 16, D)`` -> ``(T, N, 3)`` mm in ``subject``'s style (its own model for baseline)."""
    ck = variant.checkpoint_for(subject)
    return generate(ck.model, windows, variant.style_for(subject), silence)


def motion_swap(variant: TrainedVariant, motion: np.ndarray, style: np.ndarray) -> np.ndarray | None:
    """Decomposition path: content of ``motion (T, N, 3)`` decoded with ``style`` -> ``(T, N, 3)``.

    The content encoder's history is the first frame repeated (as in pass 2 of training).
    ``None`` for variants without a style input.
    """
    ck = variant.shared
    if ck is None or not ck.model.decomposition.has_style:
        return None
    model = ck.model.eval()
    h = model.history
    y = np.concatenate([np.repeat(motion[:1], h, axis=0), motion]).astype(np.float32)
    with torch.no_grad():
        codes = model.decomposition.content(torch.from_numpy(y)[None])
        s = torch.as_tensor(np.asarray(style, np.float32))[None]
        return model.decomposition.decode(codes, s)[0].numpy()


def style_code_of(variant: TrainedVariant, motion: np.ndarray) -> np.ndarray | None:
    """E_S code of one whole sequence; ``None`` for variants without a style encoder."""
    if not variant.has_encoder:
        return None
    return extract_style(variant.shared.model, motion)
