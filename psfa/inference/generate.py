"""Audio -> displacements at 25 fps, whole-sequence or in causal chunks (identical results).

Frame t's output depends on the audio windows of frames t - H .. t (H = 8 history frames), i.e. on
audio up to t / 25 s + 160 ms. Frames before the start use the audio code of a silent window.
"""

from __future__ import annotations

import numpy as np
import torch

from psfa.audio.windows import audio_windows
from psfa.inference.precision import BATCH_FRAMES, autocast, resolve_precision
from psfa.models.joint import JointModel


def _style_tensor(model: JointModel, style) -> torch.Tensor | None:
    if not model.decomposition.has_style:
        return None
    if style is None:
        raise ValueError("this model needs a style code")
    s = torch.as_tensor(np.asarray(style, dtype=np.float32), device=next(model.parameters()).device).reshape(1, -1)
    want = model.config.decomposition.style_dim
    if s.shape[1] != want:
        raise ValueError(f"style code has {s.shape[1]} values, the model needs {want}")
    return s


@torch.no_grad()
def silence_code(model: JointModel, silence: np.ndarray, precision: str = "auto") -> torch.Tensor:
    """``(1, 1, d_model)`` fp32 audio code of an all-silence window."""
    w = model.config.audio.window
    return audio_codes(model, np.tile(np.asarray(silence, np.float32), (1, w, 1)), precision)


@torch.no_grad()
def audio_codes(model: JointModel, windows: np.ndarray, precision: str = "auto",
                batch_frames: int | None = None) -> torch.Tensor:
    """``windows (T, W, D)`` -> ``(1, T, d_model)`` fp32 codes.

    Frames are independent, so they run in batches of ``batch_frames`` (default: the measured best for
    the precision, :data:`psfa.inference.precision.BATCH_FRAMES`); ``precision`` is ``auto``, ``fp32``
    or ``bf16`` (:mod:`psfa.inference.precision`).
    """
    dev = next(model.parameters()).device
    mode = resolve_precision(precision, dev)
    step = batch_frames or BATCH_FRAMES[mode]
    x = torch.as_tensor(np.asarray(windows, np.float32), device=dev)
    with autocast(mode, dev):
        parts = [model.audio(x[k:k + step][None]) for k in range(0, len(x), step)]
    return torch.cat(parts, dim=1).float()


class StreamingDecoder:
    """Causal chunked generation: feed audio windows chunk by chunk, get displacements back.

    Keeps the last H audio codes between chunks, so the concatenated output equals
    :func:`generate` on the whole sequence.
    """

    def __init__(self, model: JointModel, style, silence: np.ndarray, precision: str = "auto") -> None:
        self.model = model.eval()
        self.style = _style_tensor(model, style)
        self.precision = precision
        self.history = silence_code(model, silence, precision).expand(1, model.history, -1).clone()

    @torch.no_grad()
    def push(self, windows: np.ndarray) -> np.ndarray:
        """``windows (t, W, D)`` -> ``(t, N, 3)`` mm for those frames."""
        if len(windows) == 0:
            return np.zeros((0, self.model.num_vertices, 3), np.float32)
        codes = torch.cat([self.history, audio_codes(self.model, windows, self.precision)], dim=1)
        self.history = codes[:, -self.model.history:]
        return self.model.decomposition.decode(codes, self.style)[0].cpu().numpy()


@torch.no_grad()
def generate(model: JointModel, windows: np.ndarray, style, silence: np.ndarray, chunk: int | None = None,
             progress=None, precision: str = "auto") -> np.ndarray:
    """Displacements ``(T, N, 3)`` mm for ``windows (T, W, D)`` in style ``style (S,)``.

    ``chunk=None`` decodes the whole sequence at once; ``chunk=20`` runs causal chunks of 20 frames
    with 8 history frames (streaming), with the same result. ``precision``: see
    :mod:`psfa.inference.precision` (``fp32`` is bit-for-bit the training arithmetic).
    """
    model.eval()
    if chunk is None:
        codes = torch.cat([silence_code(model, silence, precision).expand(1, model.history, -1),
                           audio_codes(model, windows, precision)], 1)
        return model.decomposition.decode(codes, _style_tensor(model, style))[0].cpu().numpy()
    stream = StreamingDecoder(model, style, silence, precision)
    out = []
    for k in range(0, len(windows), chunk):
        out.append(stream.push(windows[k:k + chunk]))
        if progress:
            progress("animate", min(1.0, (k + chunk) / max(1, len(windows))))
    return np.concatenate(out) if out else np.zeros((0, model.num_vertices, 3), np.float32)


@torch.no_grad()
def decode_content_only(model: JointModel, windows: np.ndarray, silence: np.ndarray) -> np.ndarray:
    """Figure 15, content only: the audio's content codes decoded with a zero style code."""
    style = np.zeros(model.config.decomposition.style_dim, np.float32) if model.decomposition.has_style else None
    return generate(model, windows, style, silence)


@torch.no_grad()
def decode_style_only(model: JointModel, style, num_frames: int) -> np.ndarray:
    """Figure 15, style only: a style code decoded with all-zero content codes, ``(num_frames, N, 3)``."""
    model.eval()
    dev = next(model.parameters()).device
    codes = torch.zeros(1, num_frames + model.history, model.config.decomposition.decoder.code_dim, device=dev)
    return model.decomposition.decode(codes, _style_tensor(model, style))[0].cpu().numpy()


def audio_to_windows(audio: np.ndarray, featurizer, transcript: str | None = None,
                     fps: float = 25.0, width: int = 16) -> tuple[np.ndarray, int]:
    """Audio ``(S,)`` 16 kHz -> ``(windows (T, width, D), T)`` with ``T = floor(S / 16000 * fps)``;
    ``width`` is the model's ``config.audio.window`` (16 in the paper and the shipped base)."""
    audio = np.asarray(audio, np.float32).reshape(-1)
    num_frames = max(1, int(np.floor(audio.size / 16000.0 * fps + 1e-6)))
    feats = featurizer(audio, transcript)
    return audio_windows(feats, num_frames, featurizer.silence, video_fps=fps, width=width), num_frames
