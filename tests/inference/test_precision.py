"""bf16 inference of the audio encoder: close to fp32, streaming still equals whole-sequence, clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.windows import audio_windows
from psfa.errors import UserError
from psfa.inference import precision
from psfa.inference.generate import generate


@pytest.fixture(scope="module")
def model(tiny_model):
    return tiny_model


@pytest.fixture(scope="module")
def inputs(model):
    rng = np.random.default_rng(0)
    silence = np.full(40, -1.0, np.float32)
    win = audio_windows(rng.standard_normal((300, 40)).astype(np.float32), 150, silence)
    style = rng.standard_normal(model.config.decomposition.style_dim).astype(np.float32)
    return win, style, silence


def test_bf16_is_close_to_fp32_and_streams_identically(model, inputs):
    win, style, silence = inputs
    fp32 = generate(model, win, style, silence, precision="fp32")
    bf16 = generate(model, win, style, silence, precision="bf16")
    bf16_chunked = generate(model, win, style, silence, chunk=20, precision="bf16")
    assert bf16.dtype == np.float32 and bf16.shape == fp32.shape
    scale = np.abs(fp32).max()
    assert scale > 1e-3
    err = np.abs(bf16 - fp32).max()
    assert 0 < err < 0.02 * scale  # bf16 really ran (not bit-identical) and stays within 2% of the motion
    np.testing.assert_allclose(bf16_chunked, bf16, atol=1e-3 * scale)


def test_fp32_is_exact_whatever_the_batch(model, inputs):
    win, style, silence = inputs
    from psfa.inference.generate import audio_codes

    a = audio_codes(model, win, "fp32", batch_frames=7)
    b = audio_codes(model, win, "fp32", batch_frames=150)
    np.testing.assert_allclose(a.numpy(), b.numpy(), atol=1e-6)


def test_auto_follows_the_cpu(monkeypatch):
    monkeypatch.setattr(precision, "cpu_has_amx_bf16", lambda: True)
    assert precision.resolve_precision("auto", "cpu") == "bf16"
    assert precision.resolve_precision("auto", "cuda") == "fp32"
    monkeypatch.setattr(precision, "cpu_has_amx_bf16", lambda: False)
    assert precision.resolve_precision("auto", "cpu") == "fp32"
    assert precision.resolve_precision("bf16", "cpu") == "bf16"


def test_unknown_precision_is_a_clear_error(model, inputs):
    win, style, silence = inputs
    with pytest.raises(UserError, match="unknown inference precision 'fp8'"):
        generate(model, win, style, silence, precision="fp8")
