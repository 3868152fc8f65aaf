"""Audio/video offset of a talking clip, estimated with an audio-to-motion model, and its correction.

Users' videos often carry their own audio delay (a phone's encoder, an editor's export). Training on
such a clip teaches the model to move the lips late or early. The estimate: the model animates the
clip's audio, and the inner-lip gap it predicts is cross-correlated with the tracked gap over lags of
``-max_lag..max_lag`` frames; the best lag (refined to sub-frame precision on a parabola through the
peak) is the audio delay. A model trained on synced clips has no lag of its own, so, unlike the
speech-envelope lag of :func:`psfa.tracking.quality.lip_speech_sync` (which includes the natural lead
of the lips), a synced clip reads about 0.

It is trusted when the peak correlation is at least ``min_corr``, stands ``min_margin`` above the
correlation at lag 0 or is at lag 0, and is not at the edge of the search range; otherwise the clip
stays as it is and the report says why.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, replace

import numpy as np

from psfa.audio.features import get_featurizer
from psfa.inference.generate import audio_to_windows, generate

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class OffsetConfig:
    max_lag: int = 8
    """Search range in frames (8 = 320 ms at 25 fps)."""
    min_corr: float = 0.3
    min_margin: float = 0.03
    min_shift_ms: float = 20.0
    """Offsets below this are left alone (half a frame)."""


@dataclass
class OffsetEstimate:
    """``delay_ms`` > 0: the audio comes late (sound after the lips move)."""

    delay_ms: float
    peak_corr: float
    zero_corr: float
    trusted: bool
    reason: str
    applied: bool = False

    def to_dict(self) -> dict:
        return {k: (round(v, 3) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def _corr_at(a: np.ndarray, b: np.ndarray, lag: int) -> float:
    """Correlation of ``a[t]`` with ``b[t + lag]``."""
    n = min(len(a), len(b))
    x, y = (a[: n - lag], b[lag:n]) if lag >= 0 else (a[-lag:n], b[: n + lag])
    if len(x) < 10 or x.std() < 1e-9 or y.std() < 1e-9:
        return float("nan")
    return float(np.corrcoef(x, y)[0, 1])


def estimate_from_gaps(tracked: np.ndarray, predicted: np.ndarray, fps: float = 25.0,
                       config: OffsetConfig = OffsetConfig()) -> OffsetEstimate:
    """Offset from the tracked and the audio-predicted inner-lip gaps ``(T,)`` of one clip."""
    lags = np.arange(-config.max_lag, config.max_lag + 1)
    corrs = np.array([_corr_at(tracked, predicted, int(lag)) for lag in lags])
    if not np.isfinite(corrs).any():
        return OffsetEstimate(0.0, float("nan"), float("nan"), False, "the gaps do not vary")
    k = int(np.nanargmax(corrs))
    peak, zero = float(corrs[k]), float(corrs[config.max_lag])
    frac = 0.0
    if 0 < k < len(lags) - 1 and np.isfinite(corrs[k - 1]) and np.isfinite(corrs[k + 1]):
        den = corrs[k - 1] - 2 * corrs[k] + corrs[k + 1]
        frac = float(np.clip(0.5 * (corrs[k - 1] - corrs[k + 1]) / den, -0.5, 0.5)) if den < 0 else 0.0
    delay_ms = float((lags[k] + frac) * 1000.0 / fps)
    if peak < config.min_corr:
        return OffsetEstimate(delay_ms, peak, zero, False, f"peak correlation {peak:.2f} below {config.min_corr}")
    if k in (0, len(lags) - 1):
        return OffsetEstimate(delay_ms, peak, zero, False, "the peak lies at the edge of the search range")
    if lags[k] != 0 and peak - zero < config.min_margin:
        return OffsetEstimate(delay_ms, peak, zero, False, f"the peak stands only {peak - zero:.3f} above lag 0")
    return OffsetEstimate(delay_ms, peak, zero, True, "ok")


def _mean_style(model, styles: dict) -> np.ndarray | None:
    if not model.decomposition.has_style:
        return None
    codes = [np.asarray(v, np.float32) for v in styles.values()]
    return np.mean(codes, axis=0) if codes else np.zeros(model.config.decomposition.style_dim, np.float32)


def _gaps(model, feat, style, audio, motion, identity, topo) -> tuple[np.ndarray, np.ndarray]:
    """Tracked and audio-predicted inner-lip gaps ``(T,)`` of one clip."""
    windows, t = audio_to_windows(audio, feat, width=model.config.audio.window)
    t = min(t, len(motion))
    pred = generate(model, windows[:t], style, feat.silence, precision="fp32")
    ident = np.asarray(identity, np.float32)[None]
    return topo.lip_gap(ident + np.asarray(motion[:t], np.float32)), topo.lip_gap(ident + pred)


def estimate_offset(recording, checkpoint, config: OffsetConfig = OffsetConfig()) -> OffsetEstimate:
    """Estimate a recording's audio delay with ``checkpoint`` (the base model, say) in its mean style,
    less the model's own lag (``meta["av_lag_ms"]``, measured when the base was trained)."""
    style = _mean_style(checkpoint.model, checkpoint.meta.get("styles", {}))
    tracked, predicted = _gaps(checkpoint.model, get_featurizer(checkpoint.featurizer), style, recording.audio,
                               recording.displacements, recording.identity, checkpoint.topology)
    keep = np.asarray(recording.confidence[:len(tracked)]) > 0
    tracked = np.where(keep, tracked, np.median(tracked[keep]) if keep.any() else 0.0)
    est = estimate_from_gaps(tracked, predicted, recording.fps, config)
    est.delay_ms -= float(checkpoint.meta.get("av_lag_ms") or 0.0)
    return est


def model_lag_ms(model, featurizer, styles: dict, corpora, topology, max_clips: int = 80,
                 config: OffsetConfig = OffsetConfig()) -> dict:
    """The model's own lag: the median offset it reads on its training clips (taken as synced).

    Returns ``{"av_lag_ms", "clips", "trusted"}``; ``av_lag_ms`` is 0 when fewer than 5 clips give a
    trusted estimate.
    """
    style = _mean_style(model, styles)
    infos = [(c, i) for c in corpora for i in c.infos if i.frames >= 75]
    chosen = infos[:: max(1, len(infos) // max_clips)][:max_clips]
    delays = []
    for corpus, info in chosen:
        clip = corpus.load(info.id)
        identity = clip.identity if clip.identity is not None else topology.template
        est = estimate_from_gaps(*_gaps(model, featurizer, style, clip.audio, clip.displacements, identity, topology),
                                 25.0, config)
        if est.trusted:
            delays.append(est.delay_ms)
    lag = float(np.median(delays)) if len(delays) >= 5 else 0.0
    return {"av_lag_ms": round(lag, 1), "clips": len(chosen), "trusted": len(delays)}


def shift_audio(recording, delay_ms: float):
    """The recording with its audio advanced by ``delay_ms`` (delayed when negative), length kept."""
    n = int(round(delay_ms * recording.sample_rate / 1000.0))
    audio = np.asarray(recording.audio, np.float32)
    if n > 0:
        shifted = np.concatenate([audio[n:], np.zeros(min(n, audio.size), np.float32)])
    elif n < 0:
        shifted = np.concatenate([np.zeros(min(-n, audio.size), np.float32), audio[:n]])
    else:
        shifted = audio.copy()
    words = [(w, a - delay_ms / 1000.0, b - delay_ms / 1000.0) for w, a, b in (recording.words or [])]
    return replace(recording, audio=shifted, words=words)


def correct_offset(recording, checkpoint, config: OffsetConfig = OffsetConfig()):
    """``(recording with the audio shifted when the estimate is trusted, the estimate)``."""
    est = estimate_offset(recording, checkpoint, config)
    if est.trusted and abs(est.delay_ms) >= config.min_shift_ms:
        est.applied = True
        log.info("audio/video offset %.0f ms (correlation %.2f vs %.2f at 0): audio shifted", est.delay_ms,
                 est.peak_corr, est.zero_corr)
        return shift_audio(recording, est.delay_ms), est
    log.info("audio/video offset %.0f ms not applied: %s", est.delay_ms,
             est.reason if not est.trusted else "below the minimum shift")
    return recording, est
