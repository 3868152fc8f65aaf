"""The joint model: the decomposition network plus the audio encoder E_A feeding the same decoder."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from psfa.models.audio_encoder import AudioEncoder, AudioEncoderConfig
from psfa.models.decoder import DecoderConfig
from psfa.models.decomposition import DecompositionConfig, DecompositionNetwork
from psfa.models.dropout import use_byte_dropout
from psfa.models.mesh_sampling import MeshHierarchy, build_hierarchy
from psfa.models.spiral import SpiralEncoderConfig


@dataclass(frozen=True)
class ModelConfig:
    """Everything needed to rebuild the network (serialised into ``config.json``)."""

    audio: AudioEncoderConfig = field(default_factory=AudioEncoderConfig)
    decomposition: DecompositionConfig = field(default_factory=DecompositionConfig)

    @property
    def history(self) -> int:
        return self.decomposition.decoder.history

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModelConfig:
        dec = dict(data["decomposition"])
        spiral = dict(dec.pop("spiral"))
        decoder = dict(dec.pop("decoder"))
        for key in ("channels",):
            spiral[key] = tuple(spiral[key])
        for key in ("kernels", "channels", "hidden"):
            decoder[key] = tuple(decoder[key])
        return cls(audio=AudioEncoderConfig(**data["audio"]),
                   decomposition=DecompositionConfig(spiral=SpiralEncoderConfig(**spiral),
                                                     decoder=DecoderConfig(**decoder), **dec))


class JointModel(nn.Module):
    """E_A + (E_S, E_C, D). ``forward(windows (B, T + H, W, D), style (B, S)) -> (B, T, N, 3)`` mm."""

    def __init__(self, config: ModelConfig, hierarchy: MeshHierarchy) -> None:
        super().__init__()
        if config.audio.d_model != config.decomposition.decoder.code_dim:
            raise ValueError("audio d_model must equal the decoder's code_dim")
        if config.decomposition.content_dim != config.decomposition.decoder.code_dim:
            raise ValueError("content_dim must equal the decoder's code_dim")
        style_dim = config.decomposition.style_dim if config.decomposition.style_mode != "none" else 0
        if config.decomposition.decoder.style_dim != style_dim:
            raise ValueError(f"decoder style_dim must be {style_dim} for style_mode {config.decomposition.style_mode!r}")
        self.config = config
        self.audio_encoder = AudioEncoder(config.audio)
        self.decomposition = DecompositionNetwork(config.decomposition, hierarchy)
        use_byte_dropout(self)  # training-time speed only: same expectation, 1/128 steps of p

    @property
    def history(self) -> int:
        return self.config.history

    @property
    def num_vertices(self) -> int:
        return self.decomposition.num_vertices

    def audio(self, windows: torch.Tensor) -> torch.Tensor:
        """``(B, T, W, D)`` -> audio codes ``(B, T, d_model)``."""
        return self.audio_encoder(windows)

    def forward(self, windows: torch.Tensor, style: torch.Tensor | None) -> torch.Tensor:
        return self.decomposition.decode(self.audio(windows), style)


def build_model(config: ModelConfig, template, triangles) -> JointModel:
    """Build the mesh hierarchy for a topology (``template (N, 3)``, ``triangles (F, 3)``) and the model."""
    sp = config.decomposition.spiral
    hierarchy = build_hierarchy(template, triangles, (sp.downsample,) * len(sp.channels), sp.spiral_length)
    return JointModel(config, hierarchy)
