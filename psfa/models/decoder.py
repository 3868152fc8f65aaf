"""The shared decoder D: causal sequential module with style injection + displacement decoding."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class DecoderConfig:
    """Paper Tables 4-5.

    Causal module: Conv1d kernels 5, 3, 3 with channels 64, 128, 256, no padding (receptive field
    9 = ``history + 1``), style concatenated before every conv. Displacement decoding: FC 256, 256, 128
    (LeakyReLU 0.2), FC ``basis_size`` (linear), FC to 3N (linear, no bias, PCA-initialised).
    """

    code_dim: int = 64
    style_dim: int = 32
    kernels: tuple[int, ...] = (5, 3, 3)
    channels: tuple[int, ...] = (64, 128, 256)
    hidden: tuple[int, ...] = (256, 256, 128)
    basis_size: int = 50
    dropout: float = 0.1
    negative_slope: float = 0.2

    @property
    def history(self) -> int:
        """Extra past frames the causal module consumes (8 for the paper's kernels)."""
        return sum(k - 1 for k in self.kernels)


class CausalSequence(nn.Module):
    """``codes (B, T + H, code_dim)``, ``style (B, style_dim) | None`` -> ``(B, T, channels[-1])``.

    Unpadded convolutions: output frame t sees input frames t .. t + H, i.e. itself and H past frames.
    """

    def __init__(self, config: DecoderConfig) -> None:
        super().__init__()
        self.config = config
        convs = []
        c_in = config.code_dim
        for k, c_out in zip(config.kernels, config.channels):
            convs.append(nn.Conv1d(c_in + config.style_dim, c_out, k))
            c_in = c_out
        self.convs = nn.ModuleList(convs)
        self.act = nn.LeakyReLU(config.negative_slope)
        self.drop = nn.Dropout(config.dropout)

    def forward(self, codes: torch.Tensor, style: torch.Tensor | None) -> torch.Tensor:
        x = codes.transpose(1, 2)  # (B, C, T + H)
        for conv in self.convs:
            if self.config.style_dim:
                if style is None:
                    raise ValueError("this decoder needs a style code")
                x = torch.cat([x, style[:, :, None].expand(-1, -1, x.shape[2])], dim=1)
            x = self.drop(self.act(conv(x)))
        return x.transpose(1, 2)


class Decoder(nn.Module):
    """D: ``codes (B, T + H, code_dim)``, ``style (B, style_dim)`` -> displacements ``(B, T, N, 3)`` mm."""

    def __init__(self, config: DecoderConfig, num_vertices: int) -> None:
        super().__init__()
        self.config = config
        self.num_vertices = num_vertices
        self.sequence = CausalSequence(config)
        layers: list[nn.Module] = []
        c_in = config.channels[-1]
        for h in config.hidden:
            layers += [nn.Linear(c_in, h), nn.LeakyReLU(config.negative_slope)]
            c_in = h
        layers.append(nn.Linear(c_in, config.basis_size))
        self.mlp = nn.Sequential(*layers)
        self.basis = nn.Linear(config.basis_size, 3 * num_vertices, bias=False)
        # a constant displacement added to every frame: zeros, except in an enrolled subject's model
        # where enroll sets its pose anchor (psfa.pipeline); a buffer, never trained
        self.register_buffer("offset", torch.zeros(num_vertices, 3))

    def set_basis(self, components: torch.Tensor) -> None:
        """Initialise the last layer from ``(basis_size, N, 3)`` components (mm per unit coefficient)."""
        k = self.config.basis_size
        if components.shape != (k, self.num_vertices, 3):
            raise ValueError(f"basis must be ({k}, {self.num_vertices}, 3), got {tuple(components.shape)}")
        with torch.no_grad():
            self.basis.weight.copy_(components.reshape(k, -1).T)

    def set_offset(self, offset) -> None:
        """Set the constant ``(N, 3)`` mm displacement added to every output frame."""
        value = torch.as_tensor(offset, dtype=torch.float32)
        if tuple(value.shape) != (self.num_vertices, 3):
            raise ValueError(f"offset must be ({self.num_vertices}, 3), got {tuple(value.shape)}")
        with torch.no_grad():
            self.get_buffer("offset").copy_(value)

    def forward(self, codes: torch.Tensor, style: torch.Tensor | None) -> torch.Tensor:
        h = self.sequence(codes, style)
        y = self.basis(self.mlp(h))
        return y.reshape(h.shape[0], h.shape[1], self.num_vertices, 3) + self.get_buffer("offset")
