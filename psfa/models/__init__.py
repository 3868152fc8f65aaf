"""Networks of the method: E_A, E_S, E_C, the shared decoder D and the joint model."""

from psfa.models.audio_encoder import AudioEncoder, AudioEncoderConfig
from psfa.models.decoder import Decoder, DecoderConfig
from psfa.models.decomposition import DecompositionConfig, DecompositionNetwork
from psfa.models.joint import JointModel, ModelConfig, build_model
from psfa.models.spiral import ContentEncoder, SpiralEncoderConfig, StyleEncoder

__all__ = ["AudioEncoder", "AudioEncoderConfig", "ContentEncoder", "Decoder", "DecoderConfig",
           "DecompositionConfig", "DecompositionNetwork", "JointModel", "ModelConfig", "SpiralEncoderConfig",
           "StyleEncoder", "build_model"]
