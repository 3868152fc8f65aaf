"""ByteDropout: the cheap-mask dropout every model uses in training."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from psfa.models.dropout import ByteDropout, use_byte_dropout


def test_drop_rate_scale_and_expectation() -> None:
    torch.manual_seed(0)
    d = ByteDropout(0.1).train()
    assert d.p == pytest.approx(13 / 128) and d.scale == pytest.approx(128 / 115)
    x = torch.ones(400, 1000)
    y = d(x)
    dropped = (y == 0).float().mean().item()
    assert abs(dropped - d.p) < 0.003  # 400k elements: the std of the rate is 0.0005
    assert torch.all((y == 0) | torch.isclose(y, torch.tensor(d.scale)))
    assert abs(y.mean().item() - 1.0) < 0.005  # expectation kept
    rows = (y == 0).float().mean(1)  # no position is favoured: every row drops about p
    assert rows.min().item() > d.p - 0.04 and rows.max().item() < d.p + 0.04


def test_every_byte_of_the_random_words_is_used_evenly() -> None:
    torch.manual_seed(1)
    d = ByteDropout(0.5)
    keep = d.keep_mask(torch.empty(8 * 50_000)).view(-1, 8).float().mean(0)  # the 8 bytes of each word
    assert torch.all((keep - 0.5).abs() < 0.01), keep


def test_eval_is_identity_and_gradient_is_the_mask() -> None:
    d = ByteDropout(0.3)
    x = torch.randn(64, 32, requires_grad=True)
    assert d.eval()(x) is x
    d.train()
    torch.manual_seed(2)
    y = d(x)
    y.sum().backward()
    kept = y.detach() != 0
    assert torch.allclose(x.grad, kept.float() * d.scale)


def test_seeded_runs_repeat_and_zero_p_is_a_no_op() -> None:
    d = ByteDropout(0.2).train()
    x = torch.randn(1000)
    torch.manual_seed(3)
    a = d(x)
    torch.manual_seed(3)
    assert torch.equal(a, d(x))
    assert ByteDropout(0.0).train()(x) is x
    with pytest.raises(ValueError):
        ByteDropout(1.0)


def test_models_use_it_everywhere() -> None:
    from psfa.models import build_model
    from psfa.topology import get_topology
    from psfa.training.presets import get_preset

    topo = get_topology()
    model = build_model(get_preset("base").model, topo.template, topo.triangles)
    assert not any(isinstance(m, nn.Dropout) for m in model.modules())
    assert sum(isinstance(m, ByteDropout) for m in model.modules()) >= 4
    seq = use_byte_dropout(nn.Sequential(nn.Linear(2, 2), nn.Dropout(0.1), nn.Sequential(nn.Dropout(0.2))))
    assert [type(m).__name__ for m in seq.modules()].count("ByteDropout") == 2


def test_torch_dropout_restores_the_requested_p() -> None:
    from psfa.models.dropout import use_torch_dropout

    seq = use_torch_dropout(use_byte_dropout(nn.Sequential(nn.Dropout(0.1), nn.Sequential(nn.Dropout(0.25)))))
    assert [m.p for m in seq.modules() if isinstance(m, nn.Dropout)] == [0.1, 0.25]


def test_a_fine_tune_can_set_every_dropout_of_the_base_network(tmp_path) -> None:
    from psfa.models.dropout import set_dropout
    from psfa.pipeline import default_base_model
    from psfa.training.checkpoint import load_checkpoint
    from psfa.training.loop import initial_model
    from psfa.training.presets import get_preset

    base = default_base_model()
    ck = load_checkpoint(base)
    model, _ = initial_model(get_preset("fast", dropout=0.3), [], ck.topology, 0, None, base)
    drops = [m for m in model.modules() if isinstance(m, ByteDropout)]
    assert len(drops) >= 4 and {m.requested_p for m in drops} == {0.3}
    attention = [m for m in model.modules() if isinstance(m, nn.MultiheadAttention)]
    assert attention and all(m.dropout == 0.3 for m in attention)
    kept, _ = initial_model(get_preset("fast"), [], ck.topology, 0, None, base)  # None keeps the network's
    assert {m.requested_p for m in kept.modules() if isinstance(m, ByteDropout)} == {0.1}
    assert set_dropout(nn.Sequential(nn.Dropout(0.1)), 0.0)[0].threshold == 0
