"""Issue 14 item 5 for the training fast path: at equal steps, ByteDropout reaches the training loss of
``nn.Dropout`` within 2% (mean over 3 seeds; a tiny network with dropout 0.1 on a synthetic corpus)."""

from __future__ import annotations

import statistics
from dataclasses import replace

import pytest
import torch

from psfa.audio.features import get_featurizer
from psfa.data.corpus import Corpus
from psfa.data.synth import make_corpus
from psfa.models.dropout import use_torch_dropout
from psfa.topology import get_topology
from psfa.training.loop import initial_model, make_sampler
from psfa.training.presets import get_preset
from psfa.training.step import train_step

pytestmark = pytest.mark.slow

STEPS = 30


def _final_loss(corpus: Corpus, seed: int, dropout: str) -> float:
    cfg = get_preset("tiny")
    m = cfg.model
    m = replace(m, audio=replace(m.audio, dropout=0.1), decomposition=replace(
        m.decomposition, decoder=replace(m.decomposition.decoder, dropout=0.1)))
    cfg = replace(cfg, model=m, seed=seed)
    torch.manual_seed(seed)
    topo = get_topology(corpus.topology)
    sampler = make_sampler([corpus], get_featurizer(cfg.featurizer), cfg, None)
    model, cfg = initial_model(cfg, [corpus], topo, len(sampler.subjects), None, None)
    if dropout == "torch":
        use_torch_dropout(model)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    lips = torch.as_tensor(topo.lip_pairs)
    losses: list[float] = []
    while len(losses) < STEPS:
        for batch in sampler:
            losses.append(train_step(model, batch, cfg, opt, lips)["total"])
            if len(losses) == STEPS:
                break
    return statistics.mean(losses[-10:])


def test_byte_dropout_trains_like_torch_dropout(tmp_path) -> None:
    corpus = make_corpus(tmp_path / "c", subjects=3, sentences=6, seed=0)
    torch_loss = statistics.mean(_final_loss(corpus, s, "torch") for s in (0, 1, 2))
    byte_loss = statistics.mean(_final_loss(corpus, s, "byte") for s in (0, 1, 2))
    assert abs(byte_loss - torch_loss) <= 0.02 * torch_loss, (byte_loss, torch_loss)
