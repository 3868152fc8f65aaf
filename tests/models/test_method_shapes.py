"""Shapes of every module of the ``paper`` preset, its parameter count, gradients of the spiral conv."""

from __future__ import annotations

import logging

import pytest
import torch

from psfa.models import build_model
from psfa.models.spiral import SpiralConv
from psfa.training.presets import get_preset

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def paper(topology):
    torch.manual_seed(0)
    return build_model(get_preset("paper").model, topology.template, topology.triangles).eval()


def test_paper_sizes_are_the_tables(paper):
    c = paper.config
    assert (c.audio.window, c.audio.d_model, c.audio.heads, c.audio.d_ff, c.audio.encoder_layers,
            c.audio.decoder_layers, c.audio.dropout) == (16, 64, 4, 2048, 3, 1, 0.1)
    d = c.decomposition
    assert d.spiral.channels == (16, 32, 32) and d.spiral.spiral_length == 12 and d.spiral.downsample == 4
    assert d.decoder.kernels == (5, 3, 3) and d.decoder.channels == (64, 128, 256)
    assert d.decoder.hidden == (256, 256, 128) and d.decoder.basis_size == 50 and d.style_dim == 32
    assert d.content_dim == 64 and c.history == 8
    assert paper.decomposition.style_encoder.lstm.hidden_size == 32
    assert paper.decomposition.decoder.basis.bias is None


def test_paper_module_shapes(paper):
    b, t, h, n, f = 2, 20, 8, 468, paper.config.audio.feature_dim
    windows = torch.randn(b, t + h, 16, f)
    motion = torch.randn(b, t + h, n, 3)
    with torch.no_grad():
        a = paper.audio(windows)
        assert a.shape == (b, t + h, 64)
        c = paper.decomposition.content(motion)
        assert c.shape == (b, t + h, 64)
        s = paper.decomposition.style(motion)
        assert s.shape == (b, 32)
        seq = paper.decomposition.decoder.sequence(a, s)
        assert seq.shape == (b, t, 256)
        y = paper.decomposition.decode(c, s)
        assert y.shape == (b, t, n, 3)
        assert paper(windows, s).shape == (b, t, n, 3)
    params = sum(p.numel() for p in paper.parameters())
    log.info("paper preset: %d parameters", params)
    assert 1_500_000 < params < 1_800_000  # 1,649,962 with 40-d log-mel


def test_spiral_conv_gradients_match_reference():
    torch.manual_seed(0)
    spirals = torch.randint(0, 10, (10, 4))
    conv = SpiralConv(3, 5, spirals)
    x = torch.randn(2, 10, 3, requires_grad=True)
    y = conv(x)
    ref = conv.linear(x[:, spirals.reshape(-1)].reshape(2, 10, 12))
    torch.testing.assert_close(y, ref)
    (g1,) = torch.autograd.grad(y.square().sum(), x)
    (g2,) = torch.autograd.grad(ref.square().sum(), x)
    torch.testing.assert_close(g1, g2)
