from __future__ import annotations

import numpy as np
import pytest

from psfa.audio.features import LogMel, get_featurizer
from psfa.audio.frames import num_feature_frames
from psfa.audio.windows import audio_windows, window_positions
from psfa.errors import UserError

SR = 16000


def _band(features: np.ndarray, freq: float = 1000.0) -> np.ndarray:
    # mel band whose centre is closest to freq (HTK mel, 40 bands 60..7600 Hz)
    mel = lambda f: 2595 * np.log10(1 + f / 700)  # noqa: E731
    centres = np.linspace(mel(60), mel(7600), 42)[1:-1]
    return features[..., int(np.argmin(np.abs(centres - mel(freq))))]


def test_logmel_shape_and_silence(tone_burst) -> None:
    f = get_featurizer("logmel")
    assert (f.name, f.dim, f.fps) == ("logmel", 40, 50.0)
    x = f(np.zeros(SR, np.float32))
    assert x.shape == (50, 40) and x.dtype == np.float32
    assert np.allclose(x, f.silence[None])
    assert num_feature_frames(SR + 1) == 51
    # loudness normalisation: a quieter copy gives the same features
    a = tone_burst(0.5)
    assert np.allclose(f(a), f(0.1 * a), atol=1e-3)


@pytest.mark.parametrize("onset", [0.8, 1.234])
def test_tone_burst_lands_in_the_right_frames(onset: float, tone_burst) -> None:
    f = LogMel()
    band = _band(f(tone_burst(onset)))
    centres = (np.arange(band.size) + 0.5) / 50.0
    level = 0.5 * (band.max() + f.silence[0])
    first = centres[np.argmax(band > level)]
    assert abs(first - onset) <= 0.02 + 1e-9  # within one feature frame


@pytest.mark.parametrize("video_fps", [25.0, 30.0])
def test_tone_burst_in_windows(video_fps: float, tone_burst) -> None:
    f = LogMel()
    onset = 1.0
    feats = f(tone_burst(onset, length=0.3))
    t_video = int(round(onset * video_fps))
    win = audio_windows(feats, int(2 * video_fps), f.silence, video_fps=video_fps)
    assert win.shape == (int(2 * video_fps), 16, 40)
    band = _band(win[t_video])  # (16,) the window centred on the onset
    times = t_video / video_fps + (np.arange(16) - 7.5) / 50.0
    level = 0.5 * (band.max() + f.silence[0])
    first = times[np.argmax(band > level)]
    assert abs(first - onset) <= 0.02 + 1e-9
    assert band[:5].max() < level and band[-5:].min() > level  # silence before, tone after
    # windows before the audio starts read silence
    assert np.allclose(win[0, :7], f.silence)


def test_windows_exact_at_25fps_and_padding() -> None:
    feats = np.arange(20, dtype=np.float32)[:, None].repeat(2, 1)
    sil = np.array([-9.0, -9.0], np.float32)
    win = audio_windows(feats, 10, sil)
    pos = window_positions(10)
    assert np.allclose(pos, np.round(pos))  # 25 fps video, 50 fps features: no interpolation
    assert np.allclose(win[5, :, 0], np.arange(2, 18))  # frame 5 (0.2 s): feature frames 2..17
    assert np.allclose(win[0, :8, 0], -9.0) and np.allclose(win[0, 8:, 0], np.arange(8))
    assert np.allclose(win[9, -1, 0], -9.0)  # past the end: silence
    sub = audio_windows(feats, 3, sil, first_frame=5)
    assert np.allclose(sub, win[5:8])
    # interpolation at 30 fps: halfway values between frames
    w30 = audio_windows(feats, 6, sil, video_fps=30.0)
    p30 = window_positions(6, video_fps=30.0)
    inside = (p30 >= 0) & (p30 <= 19)
    assert np.allclose(w30[..., 0][inside], p30[inside], atol=1e-5)


def test_unknown_featurizer_and_concat(tone_burst) -> None:
    with pytest.raises(UserError, match="unknown featurizer"):
        get_featurizer("deepspeech")
    f = get_featurizer("logmel+logmel")
    assert f.dim == 80 and f.silence.shape == (80,)
    x = f(tone_burst(0.3, total=0.5))
    assert x.shape == (25, 80)


class _Ones:
    """A stand-in plug-in featurizer (e.g. a wav2vec2 model from a local path)."""

    name, dim, fps = "ones", 3, 50.0
    silence = np.zeros(3, np.float32)

    def __init__(self, **kw) -> None:
        self.kw = kw

    def __call__(self, audio, transcript=None):
        return np.ones((num_feature_frames(len(audio)), 3), np.float32)

    def config(self) -> dict:
        return {"name": self.name}


def test_plugin_featurizers_through_entry_points(monkeypatch) -> None:
    import psfa.audio.features as features

    class EP:
        name = "ones"

        def load(self):
            return _Ones

    monkeypatch.setattr(features, "entry_points", lambda group: [EP()] if group == "psfa.featurizers" else [])
    f = get_featurizer("ones", model_dir="/models/w2v")
    assert isinstance(f, _Ones) and f.kw == {"model_dir": "/models/w2v"}
    both = get_featurizer("logmel+ones")
    assert both.dim == 43 and both(np.zeros(3200, np.float32)).shape == (10, 43)
    with pytest.raises(UserError, match="available: logmel, logmelcmn, phones, phonectc, speechemb, speechmid, speechmidcmn, ones"):
        get_featurizer("hubert")
