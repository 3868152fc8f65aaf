"""The decomposition network: style encoder E_S, content encoder E_C and the shared decoder D.

Three style variants (for the paper's ablations): ``encoder`` (E_S, the method), ``embedding`` (one
learned code per training subject) and ``none`` (no style input at all, the baseline).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from psfa.models.decoder import Decoder, DecoderConfig
from psfa.models.mesh_sampling import MeshHierarchy
from psfa.models.spiral import ContentEncoder, SpiralEncoderConfig, StyleEncoder

STYLE_MODES = ("encoder", "embedding", "none")


@dataclass(frozen=True)
class DecompositionConfig:
    """Sizes of E_S / E_C (paper Table 3) and the decoder; ``style_mode`` selects the ablation variant."""

    spiral: SpiralEncoderConfig = field(default_factory=SpiralEncoderConfig)
    decoder: DecoderConfig = field(default_factory=DecoderConfig)
    content_dim: int = 64
    style_feature_dim: int = 32
    style_dim: int = 32
    style_mode: str = "encoder"
    num_subjects: int = 0
    """Rows of the style embedding table (``style_mode="embedding"`` only)."""


class DecompositionNetwork(nn.Module):
    """E_S, E_C and D over displacements in mm (encoders see ``y / motion_scale``)."""

    motion_scale: torch.Tensor  # buffer

    def __init__(self, config: DecompositionConfig, hierarchy: MeshHierarchy) -> None:
        super().__init__()
        if config.style_mode not in STYLE_MODES:
            raise ValueError(f"style_mode must be one of {STYLE_MODES}, got {config.style_mode!r}")
        self.config = config
        n = hierarchy.levels[0].num_vertices
        self.num_vertices = n
        self.register_buffer("motion_scale", torch.ones(()), persistent=True)
        self.content_encoder = ContentEncoder(config.spiral, hierarchy, config.content_dim)
        self.style_encoder: StyleEncoder | None = None
        self.style_embedding: nn.Embedding | None = None
        if config.style_mode == "encoder":
            self.style_encoder = StyleEncoder(config.spiral, hierarchy, config.style_feature_dim, config.style_dim)
        elif config.style_mode == "embedding":
            if config.num_subjects < 1:
                raise ValueError("style_mode='embedding' needs num_subjects >= 1")
            self.style_embedding = nn.Embedding(config.num_subjects, config.style_dim)
        self.decoder = Decoder(config.decoder, n)

    @property
    def has_style(self) -> bool:
        return self.config.style_mode != "none"

    def style(self, motion: torch.Tensor | None = None, lengths: torch.Tensor | None = None,
              subject: torch.Tensor | None = None) -> torch.Tensor | None:
        """Style code ``(B, style_dim)`` from ``motion (B, T, N, 3)`` (or ``subject (B,)`` for embeddings)."""
        if self.style_encoder is not None:
            if motion is None:
                raise ValueError("the style encoder needs a motion sequence")
            return self.style_encoder(motion / self.motion_scale, lengths)
        if self.style_embedding is not None:
            if subject is None:
                raise ValueError("the style embedding needs subject indices")
            return self.style_embedding(subject.long())
        return None

    def content(self, motion: torch.Tensor) -> torch.Tensor:
        """Content codes ``(B, T, content_dim)`` of ``motion (B, T, N, 3)``."""
        return self.content_encoder(motion / self.motion_scale)

    def decode(self, codes: torch.Tensor, style: torch.Tensor | None) -> torch.Tensor:
        """``codes (B, T + H, C)`` -> displacements ``(B, T, N, 3)`` mm."""
        return self.decoder(codes, style if self.has_style else None)

    def forward(self, motion: torch.Tensor, style: torch.Tensor | None) -> torch.Tensor:
        """Re-style ``motion (B, T + H, N, 3)`` with ``style`` -> ``(B, T, N, 3)``."""
        return self.decode(self.content(motion), style)
