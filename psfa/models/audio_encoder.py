"""E_A: audio window -> per-frame audio code (transformer encoder memory, centre-frame query)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class AudioEncoderConfig:
    """Paper Table 2: W=16 frames, d_model 64, 4 heads, d_ff 2048, 3 encoder layers, 1 decoder layer."""

    feature_dim: int = 40
    """40 = the log-mel featurizer; training sets it from the featurizer."""
    window: int = 16
    d_model: int = 64
    heads: int = 4
    d_ff: int = 2048
    encoder_layers: int = 3
    decoder_layers: int = 1
    dropout: float = 0.1


def sinusoidal_positions(length: int, dim: int) -> torch.Tensor:
    """``(length, dim)`` sine/cosine position codes (Vaswani et al.)."""
    pos = torch.arange(length, dtype=torch.float32)[:, None]
    freq = torch.exp(torch.arange(0, dim, 2, dtype=torch.float32) * (-math.log(10000.0) / dim))
    pe = torch.zeros(length, dim)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return pe


class AudioEncoder(nn.Module):
    """``(B, T, W, D)`` feature windows -> ``(B, T, d_model)`` audio codes a_t.

    Each frame's window is encoded independently, so frame t depends only on the audio inside its
    window (t/25 s - 160 ms .. t/25 s + 160 ms at W = 16; W x 10 ms each side in general).
    """

    def __init__(self, config: AudioEncoderConfig) -> None:
        super().__init__()
        self.config = config
        c = config
        self.input = nn.Linear(c.feature_dim, c.d_model)
        self.query = nn.Linear(c.feature_dim, c.d_model)
        self.register_buffer("positions", sinusoidal_positions(c.window, c.d_model), persistent=False)
        enc = nn.TransformerEncoderLayer(c.d_model, c.heads, c.d_ff, c.dropout, activation="relu", batch_first=True)
        self.encoder = nn.TransformerEncoder(enc, c.encoder_layers, enable_nested_tensor=False)
        dec = nn.TransformerDecoderLayer(c.d_model, c.heads, c.d_ff, c.dropout, activation="relu", batch_first=True)
        self.decoder = nn.TransformerDecoder(dec, c.decoder_layers)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        b, t, w, d = windows.shape
        if w != self.config.window or d != self.config.feature_dim:
            raise ValueError(f"audio windows must be (B, T, {self.config.window}, {self.config.feature_dim}), got {tuple(windows.shape)}")
        x = windows.reshape(b * t, w, d)
        memory = self.encoder(self.input(x) + self.positions)
        query = self.query(x[:, w // 2 : w // 2 + 1])
        return self.decoder(query, memory).reshape(b, t, -1)
