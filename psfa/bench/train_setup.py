"""The set-up of the training-step benchmarks: one preset's network from scratch on a corpus, its sampler,
Adam and the lip pairs (``psfa.bench.method``'s throughput and ``psfa.bench.train_profile``)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from psfa.audio.features import get_featurizer
from psfa.data.corpus import Corpus
from psfa.data.sampler import PairBatch, PairSampler
from psfa.models.dropout import use_torch_dropout
from psfa.models.joint import JointModel
from psfa.topology import get_topology
from psfa.training.loop import initial_model, make_sampler
from psfa.training.presets import BASE_FEATURE_DIM, BASE_FEATURIZER, TrainConfig, get_preset


@dataclass
class StepSetup:
    """What :func:`psfa.training.step.train_step` takes, besides a batch of :attr:`sampler`."""

    model: JointModel
    config: TrainConfig
    optimizer: torch.optim.Optimizer
    lip_pairs: torch.Tensor
    """``(K, 2)`` vertex indices of the topology's upper/lower lip pairs."""
    sampler: PairSampler


def scratch_config(preset: str) -> TrainConfig:
    """``preset`` from scratch (``init="scratch"``, nothing frozen), with the featurizer its network reads:
    a preset with the base's network (``fast``, which fine-tunes the base) gets the base's featurizer
    (``logmel+speechemb``), not its own default (``logmel``, what it reads from a base checkpoint)."""
    cfg = replace(get_preset(preset), init="scratch", frozen=())
    if cfg.model.audio.feature_dim == BASE_FEATURE_DIM:
        cfg = replace(cfg, featurizer=BASE_FEATURIZER)
    return cfg


def step_setup(corpus_dir: Path, preset: str, dropout: str = "byte") -> StepSetup:
    """The network of ``preset`` from scratch (PCA-initialised on the corpus at ``corpus_dir``), with
    ``byte`` (:class:`~psfa.models.dropout.ByteDropout`, as trained) or ``torch`` (``nn.Dropout``) dropout."""
    corpus = Corpus(corpus_dir)
    topo = get_topology(corpus.topology)
    cfg = scratch_config(preset)
    sampler = make_sampler([corpus], get_featurizer(cfg.featurizer), cfg, None)
    model, cfg = initial_model(cfg, [corpus], topo, len(sampler.subjects), None, None)
    if dropout == "torch":
        use_torch_dropout(model)
    elif dropout != "byte":
        raise ValueError(f"dropout must be 'byte' or 'torch', got {dropout!r}")
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    return StepSetup(model, cfg, opt, torch.as_tensor(topo.lip_pairs), sampler)


def endless_batches(sampler: PairSampler) -> Iterator[PairBatch]:
    """The sampler's batches, epoch after epoch."""
    while True:
        yield from sampler
