"""SpiralNet++ layers and the per-frame mesh encoders (style and content encoders share this body).

Spiral convolution gathers, for every vertex, the features of its spiral (``(N, L)`` indices) and
applies one linear layer to the concatenation. The gather is an ``index_select`` whose backward is a
row-wise ``index_add_`` (cheap), never an ``index_put`` with accumulation.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from psfa.models.mesh_sampling import MeshHierarchy


@dataclass(frozen=True)
class SpiralEncoderConfig:
    """SpiralNet++ encoder sizes (paper Table 3: spiral length 12, channels 16, 32, 32, down by 4)."""

    channels: tuple[int, ...] = (16, 32, 32)
    spiral_length: int = 12
    downsample: int = 4
    negative_slope: float = 0.2


class SpiralConv(nn.Module):
    """``(B, N, C_in) -> (B, N, C_out)`` spiral convolution on one mesh level."""

    spirals: torch.Tensor  # buffer

    def __init__(self, in_channels: int, out_channels: int, spirals: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("spirals", spirals.long().reshape(-1).clone(), persistent=True)
        self.num_vertices, self.length = int(spirals.shape[0]), int(spirals.shape[1])
        self.linear = nn.Linear(in_channels * self.length, out_channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        gathered = x.index_select(1, self.spirals).reshape(b, n, self.length * c)
        return self.linear(gathered)


class SpiralEncoder(nn.Module):
    """Per-frame mesh encoder: spiral conv + LeakyReLU + downsampling per level, then one FC.

    ``forward(y (B, N, 3)) -> (B, out_dim)``; any leading dims are flattened and restored.
    """

    def __init__(self, config: SpiralEncoderConfig, hierarchy: MeshHierarchy, out_dim: int, in_channels: int = 3) -> None:
        super().__init__()
        if len(hierarchy.levels) < len(config.channels) + 1:
            raise ValueError("mesh hierarchy has fewer levels than the encoder needs")
        self.config = config
        convs, downs = [], []
        c_in = in_channels
        for level, c_out in enumerate(config.channels):
            spirals = torch.tensor(hierarchy.levels[level].spirals, dtype=torch.long)
            convs.append(SpiralConv(c_in, c_out, spirals))
            downs.append(torch.tensor(hierarchy.down[level], dtype=torch.long))
            c_in = c_out
        self.convs = nn.ModuleList(convs)
        for k, d in enumerate(downs):
            self.register_buffer(f"down{k}", d, persistent=True)
        self.act = nn.LeakyReLU(config.negative_slope)
        last = hierarchy.levels[len(config.channels)].num_vertices
        self.fc = nn.Linear(last * c_in, out_dim)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        lead = y.shape[:-2]
        x = y.reshape(-1, y.shape[-2], y.shape[-1])
        for k, conv in enumerate(self.convs):
            x = self.act(conv(x))
            x = x.index_select(1, getattr(self, f"down{k}"))
        return self.fc(x.reshape(x.shape[0], -1)).reshape(*lead, -1)


class ContentEncoder(nn.Module):
    """E_C: ``(B, T, N, 3)`` displacements -> ``(B, T, content_dim)`` per-frame content codes."""

    def __init__(self, config: SpiralEncoderConfig, hierarchy: MeshHierarchy, content_dim: int) -> None:
        super().__init__()
        self.body = SpiralEncoder(config, hierarchy, content_dim)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return self.body(y)


class StyleEncoder(nn.Module):
    """E_S: ``(B, T, N, 3)`` -> style code ``(B, style_dim)``.

    SpiralNet++ per frame -> FC to ``feature_dim`` -> 1-layer unidirectional LSTM; the code is the last
    hidden state over the whole sequence (``lengths (B,)`` selects it for right-padded batches).
    """

    def __init__(self, config: SpiralEncoderConfig, hierarchy: MeshHierarchy, feature_dim: int, style_dim: int) -> None:
        super().__init__()
        self.body = SpiralEncoder(config, hierarchy, feature_dim)
        self.lstm = nn.LSTM(feature_dim, style_dim, num_layers=1, batch_first=True)

    def forward(self, y: torch.Tensor, lengths: torch.Tensor | None = None) -> torch.Tensor:
        h, _ = self.lstm(self.body(y))  # (B, T, style_dim)
        if lengths is None:
            return h[:, -1]
        idx = (lengths.long() - 1).clamp(min=0).to(h.device)
        return h[torch.arange(h.shape[0], device=h.device), idx]
