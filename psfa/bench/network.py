"""Network speed: FLOPs per output frame, achieved / peak FLOP/s, real-time factors, chunked vs naive.

Measured on a randomly initialised network of each preset (speed does not depend on the weights)
on the default topology. Timings are the best of several repeats (the machine may be shared).
"""

from __future__ import annotations

import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from psfa.audio.features import get_featurizer
from psfa.inference.generate import StreamingDecoder, audio_codes, audio_to_windows, generate
from psfa.inference.precision import resolve_precision
from psfa.models.joint import build_model
from psfa.topology import get_topology
from psfa.training.checkpoint import load_checkpoint
from psfa.training.presets import get_preset

log = logging.getLogger(__name__)


def _median_seconds(fn, repeats: int) -> float:
    """Best of ``repeats`` timed calls after a warm-up: on a shared machine the fastest run is the one
    least disturbed by other processes (a median would mix in their load)."""
    fn()  # warm up (allocations, oneDNN kernels)
    out = []
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return min(out)


def build_network(preset: str, featurizer: str = "logmel"):
    """A randomly initialised model of ``preset`` on the default topology, and its featurizer."""
    cfg = get_preset(preset)
    feat = get_featurizer(cfg.featurizer or featurizer)
    mc = cfg.model
    if mc.audio.feature_dim != feat.dim:
        mc = replace(mc, audio=replace(mc.audio, feature_dim=feat.dim))
    if mc.decomposition.style_mode == "embedding":
        mc = replace(mc, decomposition=replace(mc.decomposition, num_subjects=1))
    torch.manual_seed(0)
    topo = get_topology()
    model = build_model(mc, topo.template, topo.triangles).eval()
    return model, feat


def test_audio(seconds: float, seed: int = 0) -> np.ndarray:
    """Speech-like test signal (voiced harmonics with a syllable envelope), 16 kHz."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * 16000)) / 16000.0
    f0 = 120 + 20 * np.sin(2 * np.pi * 0.5 * t)
    phase = 2 * np.pi * np.cumsum(f0) / 16000.0
    voiced = sum(np.sin(k * phase) / k for k in range(1, 8))
    env = 0.5 * (1 + np.sin(2 * np.pi * 4.0 * t)) ** 2
    return (0.1 * voiced * env + 0.005 * rng.standard_normal(t.size)).astype(np.float32)


def flops_per_frame(model, windows: np.ndarray, style, silence) -> float:
    """FLOPs (multiply-add = 2) of whole-sequence generation, divided by the output frames.

    PyTorch's fused transformer fast path (``_transformer_encoder_layer_fwd``, used at inference) is
    invisible to the flop counter, which then misses the audio encoder almost entirely (about 16x too
    few FLOPs for ``paper``); the count therefore runs with the fast path off (same arithmetic).
    """
    from torch.utils.flop_counter import FlopCounterMode

    was_enabled = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with FlopCounterMode(display=False) as counter:
            generate(model, windows, style, silence)
    finally:
        torch.backends.mha.set_fastpath_enabled(was_enabled)
    return counter.get_total_flops() / len(windows)


def naive_frame(model, windows_t: np.ndarray, style) -> np.ndarray:
    """Per-window recompute: the 9 audio windows ending at frame t through E_A, decode 1 frame."""
    with torch.no_grad():
        codes = model.audio(torch.as_tensor(windows_t[None]))
        s = None if style is None else torch.as_tensor(style)[None]
        return model.decomposition.decode(codes, s)[0, -1].numpy()


def measure_network(preset: str, seconds: float, repeats: int, chunk: int, peak_flops: float,
                    peak_flops_bf16: float | None = None) -> dict:
    with torch.no_grad():
        return _measure_network(preset, seconds, repeats, chunk, peak_flops, peak_flops_bf16)


def _measure_network(preset: str, seconds: float, repeats: int, chunk: int, peak_flops: float,
                     peak_flops_bf16: float | None) -> dict:
    model, feat = build_network(preset)
    style = (np.zeros(model.config.decomposition.style_dim, np.float32)
             if model.decomposition.has_style else None)
    audio = test_audio(seconds)
    windows, frames = audio_to_windows(audio, feat, width=model.config.audio.window)
    default = resolve_precision("auto")
    t_feat = _median_seconds(lambda: audio_to_windows(audio, feat, width=model.config.audio.window), repeats)
    t_by = {p: _median_seconds(lambda p=p: generate(model, windows, style, feat.silence, precision=p), repeats)
            for p in ("fp32", "bf16")}
    t_net = t_by[default]
    fpf = flops_per_frame(model, windows, style, feat.silence)
    threads = torch.get_num_threads()
    try:  # one thread: what one request gets when the worker serves several at once (and robust to load)
        torch.set_num_threads(1)
        t_net1 = _median_seconds(lambda: generate(model, windows, style, feat.silence), repeats)
    finally:
        torch.set_num_threads(threads)

    def chunked():
        stream = StreamingDecoder(model, style, feat.silence)
        for k in range(0, frames, chunk):
            stream.push(windows[k:k + chunk])

    t_chunk = _median_seconds(chunked, repeats)
    # naive: every output frame recomputes its receptive field (H + 1 windows); timed on a sample
    h = model.history
    padded = np.concatenate([np.repeat(feat.silence[None, None], h, 0).repeat(windows.shape[1], 1), windows])
    sample = min(frames, 25 if seconds < 5 else 100)
    t_naive = _median_seconds(lambda: [naive_frame(model, padded[t:t + h + 1], style) for t in range(sample)],
                              max(1, repeats - 1)) * frames / sample
    achieved = fpf * frames / t_net
    peak_default = peak_flops_bf16 if default == "bf16" and peak_flops_bf16 else peak_flops
    return {
        "preset": preset, "parameters": int(sum(p.numel() for p in model.parameters())),
        "audio_seconds": seconds, "frames": frames, "threads": torch.get_num_threads(),
        "precision": default,
        "flops_per_frame": fpf, "achieved_flops": achieved, "peak_matmul_flops": peak_flops,
        "peak_matmul_flops_bf16": peak_flops_bf16,
        "achieved_to_peak": achieved / peak_default if peak_default else float("nan"),
        "achieved_to_fp32_peak": achieved / peak_flops if peak_flops else float("nan"),
        "network_rtf": seconds / t_net,
        "network_rtf_fp32": seconds / t_by["fp32"],
        "network_rtf_bf16": seconds / t_by["bf16"],
        "network_rtf_1thread": seconds / t_net1,
        "end_to_end_rtf": seconds / (t_net + t_feat),
        "features_rtf": seconds / t_feat,
        "chunked_rtf": seconds / t_chunk, "chunk_frames": chunk,
        "naive_rtf": seconds / t_naive,
        "chunked_vs_naive_gain": t_naive / t_chunk,
        "chunk_latency_ms": 1000 * t_chunk / max(1, -(-frames // chunk)),
        "batch_sweep_rtf": batch_sweep(model, windows, seconds, repeats),
    }


def batch_sweep(model, windows: np.ndarray, seconds: float, repeats: int,
                sizes: tuple[int, ...] = (32, 64, 128, 256, 512)) -> dict:
    """Audio-encoder real-time factor per frames-per-call and precision (chooses ``BATCH_FRAMES``)."""
    return {p: {str(b): round(seconds / _median_seconds(lambda p=p, b=b: audio_codes(model, windows, p, b), repeats), 1)
                for b in sizes} for p in ("fp32", "bf16")}


def precision_error(checkpoint: Path | str, seconds: float = 20.0) -> dict:
    """bf16 against fp32 inference of a trained checkpoint on speech-like audio: displacement differences
    in mm (all vertices and lip vertices), next to the size of the motion itself."""
    ck = load_checkpoint(checkpoint)
    feat = get_featurizer(ck.featurizer)
    windows, _ = audio_to_windows(test_audio(seconds, seed=3), feat, width=ck.model.config.audio.window)
    style = (np.zeros(ck.model.config.decomposition.style_dim, np.float32)
             if ck.model.decomposition.has_style else None)
    ref = generate(ck.model, windows, style, feat.silence, precision="fp32")
    low = generate(ck.model, windows, style, feat.silence, precision="bf16")
    diff = np.linalg.norm(low - ref, axis=-1)
    lips = ck.topology.regions["lips"]
    motion = np.linalg.norm(ref - ref.mean(0), axis=-1)
    return {"checkpoint": str(checkpoint), "audio_seconds": seconds,
            "mean_abs_diff_mm": float(diff.mean()), "max_abs_diff_mm": float(diff.max()),
            "lip_mean_abs_diff_mm": float(diff[:, lips].mean()),
            "motion_mean_mm": float(motion.mean()), "lip_motion_mean_mm": float(motion[:, lips].mean())}
