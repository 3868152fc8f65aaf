"""Style codes: from one whole motion sequence (the paper's generation recipe), per subject, blends."""

from __future__ import annotations

import numpy as np
import torch

from psfa.models.joint import JointModel


@torch.no_grad()
def extract_style(model: JointModel, motion: np.ndarray | torch.Tensor, frame_chunk: int = 256) -> np.ndarray:
    """Style code ``(S,)`` of ``motion (T, N, 3)`` mm: E_S over the whole unpadded sequence.

    The per-frame SpiralNet++ runs in chunks of ``frame_chunk`` frames (memory), the LSTM over all.
    """
    enc = model.decomposition.style_encoder
    if enc is None:
        raise ValueError(f"a {model.config.decomposition.style_mode!r} model has no style encoder")
    was_training = model.training
    model.eval()
    dev = next(model.parameters()).device
    y = torch.as_tensor(np.asarray(motion, dtype=np.float32), device=dev)
    if y.ndim != 3 or y.shape[1:] != (model.num_vertices, 3):
        raise ValueError(f"motion must be (T, {model.num_vertices}, 3), got {tuple(y.shape)}")
    y = y / model.decomposition.motion_scale
    feats = torch.cat([enc.body(y[k:k + frame_chunk]) for k in range(0, len(y), frame_chunk)])
    h, _ = enc.lstm(feats[None])
    model.train(was_training)
    return h[0, -1].cpu().numpy().astype(np.float32)


def subject_styles(model: JointModel, corpora, subjects: list[str]) -> dict[str, list[float]]:
    """One code per subject: from the subject's longest clip (encoder) or its embedding row."""
    out: dict[str, list[float]] = {}
    emb = model.decomposition.style_embedding
    for k, subject in enumerate(subjects):
        if emb is not None:
            out[subject] = emb.weight[k].detach().cpu().numpy().astype(float).round(6).tolist()
            continue
        best = None
        for corpus in corpora:
            for info in corpus.clips_of(subject):
                if best is None or info.frames > best[1].frames:
                    best = (corpus, info)
        if best is None:
            continue
        code = extract_style(model, best[0].load(best[1].id).displacements)
        out[subject] = code.astype(float).round(6).tolist()
    return out


def interpolate_styles(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """Linear blend ``(1 - alpha) a + alpha b`` of two style codes (alpha may leave [0, 1] to exaggerate)."""
    a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
    if a.shape != b.shape:
        raise ValueError(f"style codes differ in shape: {a.shape} vs {b.shape}")
    return ((1.0 - alpha) * a + alpha * b).astype(np.float32)
