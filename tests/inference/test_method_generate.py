"""Causality, streaming == whole sequence, style-only / content-only decoding, interpolation."""

from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.features import get_featurizer
from psfa.audio.windows import audio_windows
from psfa.inference.generate import decode_content_only, decode_style_only, generate
from psfa.inference.style import interpolate_styles


@pytest.fixture(scope="module")
def model(tiny_model):
    return tiny_model


def _style(model):
    return np.random.default_rng(1).standard_normal(model.config.decomposition.style_dim).astype(np.float32)


def test_chunked_equals_whole_sequence(model):
    rng = np.random.default_rng(0)
    feats = rng.standard_normal((130, 40)).astype(np.float32)
    silence = np.full(40, -1.0, np.float32)
    win = audio_windows(feats, 63, silence)
    whole = generate(model, win, _style(model), silence)
    chunked = generate(model, win, _style(model), silence, chunk=20)
    assert whole.shape == chunked.shape == (63, 468, 3)
    np.testing.assert_allclose(chunked, whole, atol=1e-5, rtol=1e-5)
    assert np.abs(whole).max() > 1e-3


def test_changing_features_after_t_plus_160ms_changes_nothing_up_to_t(model):
    rng = np.random.default_rng(0)
    silence = np.full(40, -1.0, np.float32)
    feats = rng.standard_normal((100, 40)).astype(np.float32)
    t = 20
    base = generate(model, audio_windows(feats, 50, silence), _style(model), silence)
    changed = feats.copy()
    first_future = int(round((t / 25 + 0.160) * 50))  # feature frames describing audio after t/25 + 160 ms
    changed[first_future:] = rng.standard_normal(changed[first_future:].shape)
    out = generate(model, audio_windows(changed, 50, silence), _style(model), silence)
    np.testing.assert_array_equal(out[: t + 1], base[: t + 1])
    assert np.abs(out[t + 1:] - base[t + 1:]).max() > 1e-4  # the future does matter
    # one feature frame earlier is inside frame t's window: it must change frame t
    changed2 = feats.copy()
    changed2[first_future - 1] += 3.0
    out2 = generate(model, audio_windows(changed2, 50, silence), _style(model), silence)
    np.testing.assert_array_equal(out2[:t - 8], base[:t - 8])
    assert np.abs(out2[t] - base[t]).max() > 1e-6


def test_changing_audio_after_t_plus_160ms_changes_nothing_up_to_t(model):
    """End to end from samples (log-mel with its per-call loudness normalisation off, which is global).

    The log-mel frame k covers 20 ms but its 25 ms analysis window reaches 2.5 ms further.
    """
    feat = get_featurizer("logmel", normalize_loudness=False)
    rng = np.random.default_rng(0)
    audio = (0.1 * rng.standard_normal(16000 * 2)).astype(np.float32)
    t = 17
    cut = int(round((t / 25 + 0.160 + 0.0025) * 16000))
    changed = audio.copy()
    changed[cut:] = (0.3 * rng.standard_normal(changed[cut:].shape)).astype(np.float32)
    outs = [generate(model, audio_windows(feat(a), 50, feat.silence), _style(model), feat.silence) for a in (audio, changed)]
    np.testing.assert_array_equal(outs[0][: t + 1], outs[1][: t + 1])
    assert np.abs(outs[0][t + 1:] - outs[1][t + 1:]).max() > 1e-5


def test_style_only_and_content_only(model):
    silence = np.full(40, -1.0, np.float32)
    win = audio_windows(np.random.default_rng(0).standard_normal((60, 40)).astype(np.float32), 30, silence)
    c = decode_content_only(model, win, silence)
    s = decode_style_only(model, _style(model), 30)
    assert c.shape == s.shape == (30, 468, 3)
    assert np.allclose(s, s[0], atol=1e-5)  # no content: constant over time


def test_interpolation_endpoints():
    a, b = np.zeros(4, np.float32), np.ones(4, np.float32)
    np.testing.assert_array_equal(interpolate_styles(a, b, 0.0), a)
    np.testing.assert_array_equal(interpolate_styles(a, b, 1.0), b)
    np.testing.assert_allclose(interpolate_styles(a, b, 0.25), 0.25)
    with pytest.raises(ValueError):
        interpolate_styles(a, np.ones(3), 0.5)
