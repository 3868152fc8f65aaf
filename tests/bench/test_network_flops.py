"""The FLOP count of the speed benchmark sees the whole audio encoder (not just what the fused
transformer path leaves visible)."""

from __future__ import annotations

import torch

from psfa.bench.network import build_network, flops_per_frame
from psfa.bench.network import test_audio as speech_like_audio
from psfa.inference.generate import audio_to_windows


def test_paper_flops_cover_the_transformer_feed_forward() -> None:
    model, feat = build_network("paper")
    style = torch.zeros(model.config.decomposition.style_dim).numpy()
    windows, _ = audio_to_windows(speech_like_audio(1.0), feat)
    fpf = flops_per_frame(model, windows, style, feat.silence)
    # Lower bound from the paper's sizes alone: 3 encoder layers x 16 tokens x the d_ff=2048
    # feed-forward (64 -> 2048 -> 64), 2 FLOPs per multiply-add.
    feed_forward = 3 * 16 * 2 * (64 * 2048 * 2)
    assert fpf > feed_forward
    assert fpf < 4 * feed_forward  # and nothing wildly over-counted
    assert torch.backends.mha.get_fastpath_enabled()  # restored for inference
