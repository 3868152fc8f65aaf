"""Typed configurations of the benchmark protocols, with the ``default`` / ``quick`` / ``tiny`` sizes.

``default`` is what ``psfa bench quality`` / ``speed`` run (about 30 minutes each on the 2-core
development machine); ``quick`` is the CI size (under 5 minutes); ``tiny`` only proves the code path
(tests).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from psfa.errors import UserError

#: Every variant the quality benchmark can train: the method and the paper's ablations.
ALL_VARIANTS = ("full", "baseline", "naive-style-encoder", "style-embedding", "no-swap", "no-pq", "no-cycle",
                "no-two-pass")
#: Real clips only: what the enroll job itself does (fine-tune the shipped base model, preset ``fast``).
SERVICE_VARIANT = "service"
#: The four the paper compares on real subjects (its Table 6 ordering).
REAL_VARIANTS = ("full", "style-embedding", "baseline", "naive-style-encoder")

SIZES = ("default", "quick", "tiny")


@dataclass(frozen=True)
class TrainBudget:
    """How each variant is trained: a preset's network, capped by steps and seconds.

    ``baseline`` trains one model per subject on that subject's data only; each gets
    ``1 / subjects`` of the budget (the same number of passes over each clip as a shared model).
    """

    preset: str = "base"
    max_steps: int = 120
    max_seconds: float = 240.0
    """A safety cap only: variants are compared at equal steps."""
    batch_pairs: int = 8
    lr: float | None = None
    seed: int = 0
    featurizer: str | None = None
    """Audio features of every variant (``None``: the preset's, ``logmel``); e.g. ``logmel+phones``."""


#: The default training budget of the quality protocols. On the 2-core development machine eight variants
#: must train within the 30-minute limit; the ``tiny`` network reaches 1000 steps of 4 pairs in about
#: 1-4 minutes per variant, the ``base`` network about 120 (it fits almost nothing in 120 steps, so the
#: earlier rankings measured how fast each variant starts, not what it learns). A machine with a GPU
#: can pass ``--preset base --steps N`` (or ``paper``).
BENCH_BUDGET = TrainBudget(preset="tiny", max_steps=1000, max_seconds=300.0, batch_pairs=4, lr=1e-3)


@dataclass(frozen=True)
class SyntheticQualityConfig:
    """The quality protocol on a generated corpus with exact style-swap ground truth."""

    subjects: int = 6
    sentences: int = 12
    heldout: int = 2
    """Sentences held out per subject (never trained on; every metric is measured on them)."""
    corpus_seed: int = 0
    variants: tuple[str, ...] = ALL_VARIANTS
    budget: TrainBudget = BENCH_BUDGET
    size: str = "default"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class RealQualityConfig:
    """The quality protocol on a real person's clips (tracked, trained with auxiliary corpora)."""

    variants: tuple[str, ...] = REAL_VARIANTS
    budget: TrainBudget = replace(BENCH_BUDGET, max_steps=600, max_seconds=240.0)
    """Four variants per person (three persons): 600 steps keep a person near 10 minutes here."""
    synthetic_subjects: int = 4
    """The synthetic auxiliary corpus (what the service replays when no operator corpus is set)."""
    synthetic_sentences: int = 5
    render_size: int = 256
    render_seconds: float = 10.0
    """Length of the side-by-side MP4 per person (the first validation seconds)."""
    size: str = "default"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SpeedConfig:
    """The speed protocol: how long each measurement runs."""

    audio_seconds: float = 60.0
    """Length of the speech the inference measurements animate."""
    repeats: int = 3
    chunk: int = 20
    presets: tuple[str, ...] = ("fast", "paper")
    topics: tuple[str, ...] = ("corpus_audio", "outputs", "tracking", "service", "method", "train_profile")
    """Per-topic benchmarks (``psfa/bench/<topic>.py``) to run and merge."""
    deadline_s: float | None = None
    """Start no further per-topic suite once the run has taken this long (CI's time limit)."""
    size: str = "default"

    def to_dict(self) -> dict:
        return asdict(self)


def _check_size(size: str) -> None:
    if size not in SIZES:
        raise UserError(f"unknown benchmark size {size!r}; one of {', '.join(SIZES)}")


def synthetic_config(size: str = "default", variants: tuple[str, ...] | None = None) -> SyntheticQualityConfig:
    _check_size(size)
    cfg = SyntheticQualityConfig(size=size)
    if size == "quick":
        cfg = replace(cfg, subjects=3, sentences=6, heldout=1,
                      budget=TrainBudget(preset="tiny", max_steps=30, max_seconds=15.0, batch_pairs=4, lr=1e-3))
    elif size == "tiny":
        cfg = replace(cfg, subjects=2, sentences=3, heldout=1,
                      budget=TrainBudget(preset="tiny", max_steps=2, max_seconds=20.0, batch_pairs=2, lr=1e-3))
    if variants:
        chosen = tuple(v for v in check_variants(variants) if v != SERVICE_VARIANT)
        cfg = replace(cfg, variants=chosen or cfg.variants)
    return cfg


def real_config(size: str = "default", variants: tuple[str, ...] | None = None) -> RealQualityConfig:
    _check_size(size)
    cfg = RealQualityConfig(size=size)
    if size == "quick":
        cfg = replace(cfg, budget=TrainBudget(preset="tiny", max_steps=30, max_seconds=15.0, batch_pairs=4, lr=1e-3),
                      synthetic_subjects=2, synthetic_sentences=3, render_seconds=4.0, render_size=128)
    elif size == "tiny":
        cfg = replace(cfg, budget=TrainBudget(preset="tiny", max_steps=2, max_seconds=20.0, batch_pairs=2, lr=1e-3),
                      synthetic_subjects=2, synthetic_sentences=2, render_seconds=1.0, render_size=64)
    if variants:
        cfg = replace(cfg, variants=check_variants(variants))
    return cfg


def speed_config(size: str = "default") -> SpeedConfig:
    _check_size(size)
    if size == "quick":
        return SpeedConfig(audio_seconds=5.0, repeats=3, deadline_s=150.0, size=size)
    if size == "tiny":
        return SpeedConfig(audio_seconds=1.0, repeats=1, presets=("tiny",), topics=(), size=size)
    return SpeedConfig()


def with_budget(cfg, preset: str | None = None, steps: int | None = None, seconds: float | None = None,
                featurizer: str | None = None):
    """``cfg`` (a synthetic or real config) with its training budget overridden where given."""
    b = cfg.budget
    b = replace(b, preset=preset or b.preset, max_steps=steps or b.max_steps, max_seconds=seconds or b.max_seconds,
                featurizer=featurizer or b.featurizer)
    return replace(cfg, budget=b)


def check_variants(names) -> tuple[str, ...]:
    out = tuple(n.strip() for n in names if n.strip())
    bad = [n for n in out if n not in ALL_VARIANTS + (SERVICE_VARIANT,)]
    if bad:
        raise UserError(f"unknown variant(s) {', '.join(bad)}; choose from {', '.join(ALL_VARIANTS)}")
    if not out:
        raise UserError("no variants given")
    return out


#: Which shared-data videos the ARKit and tracking benchmarks measure on (not in code: data).
CLIPS = Path(__file__).with_name("data") / "clips.json"


def bench_clips(section: str) -> dict:
    """The ``section`` (``arkit``, ``tracking``) of psfa/bench/data/clips.json: file names under videos/."""
    return json.loads(CLIPS.read_text())[section]
