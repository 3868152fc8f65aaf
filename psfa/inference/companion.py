"""The companion model: a second enrolled model of the subject whose displacements are averaged with
the first's.

Enroll (:func:`psfa.pipeline.enroll`) fine-tunes two bases on the subject when the preset asks for it
(``TrainConfig.companion_lr``): the shipped base (``logmel+speechemb``, psfa/assets/base) into the
checkpoint folder and the companion base (``logmel+phonectc``, psfa/assets/base_phonectc) into the
folder's ``companion/`` subfolder, each with its own pose anchor and its own style code (kept as
``style_code`` in the companion's meta.json). The first opens too little on some syllables, the second
too far on some wrong ones; the mean of the two scored better than either on every seed pairing
measured on other sessions of the protocol persons (docs/benchmarks/quality-enroll-ensemble: static
ratio 0.741-0.756 against 0.764, lip-gap correlation 0.64-0.66 against 0.56, closure recall 0.81-0.86
against 0.69).

The first model stays *the* checkpoint: the style version's code, identity, closure shape and topology
are its; the companion only adds its prediction (:func:`predict`). Streaming, which cannot run the
phone recogniser in chunks, uses the first model alone, and so does a request that asks for ``first``
(:data:`MODEL_CHOICES`: a latency-bound caller; the recogniser is most of a two-model animation's time).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from psfa.errors import UserError
from psfa.inference.generate import audio_to_windows, generate

log = logging.getLogger(__name__)

#: the companion's folder inside an enrolled checkpoint folder
COMPANION = "companion"
#: which of a style's models animate a request: ``all`` (the mean of both, the default) or ``first`` (the
#: first model alone: about a quarter of the time through the API on a 10 s clip, at the single model's quality)
MODEL_CHOICES = ("all", "first")


@dataclass(frozen=True)
class Companion:
    """A loaded companion: its checkpoint, its featurizer and the subject's style code in it
    (``(style_dim,)``, None for a model without style)."""

    ck: Any
    feat: Any
    style: np.ndarray | None


def companion_dir(checkpoint_dir: Path | str) -> Path | None:
    """The companion folder of an enrolled checkpoint, None when it was enrolled without one."""
    folder = Path(checkpoint_dir) / COMPANION
    return folder if (folder / "meta.json").is_file() else None


def companion_of(ck, feat) -> Companion:
    """A loaded companion checkpoint ``ck`` with its featurizer ``feat`` and the style code enroll kept."""
    style = None
    if ck.model.decomposition.has_style:
        style = np.asarray(ck.meta.get("style_code", []), np.float32).reshape(-1)
        if style.size != ck.model.config.decomposition.style_dim:
            raise UserError(f"companion {ck.path} keeps {style.size} style values; its network needs "
                            f"{ck.model.config.decomposition.style_dim}", code="invalid-checkpoint")
    return Companion(ck, feat, style)


def for_style(companion: Companion | None, ck, style_code, models: str = "all") -> Companion | None:
    """The companion to run beside ``ck`` for one request: ``companion`` when ``style_code`` is the enrolled
    subject's own (the first model's ``style_code`` in ``ck.meta``) and ``models`` is ``all``, else None.
    The companion knows that subject's style only, so a mix or another subject's code animates with the
    first model alone; so does ``models`` ``first`` (:data:`MODEL_CHOICES`)."""
    if models not in MODEL_CHOICES:
        raise UserError(f"models must be one of {', '.join(MODEL_CHOICES)}; got {models!r}")
    if companion is None or models == "first":
        return None
    own = np.asarray(ck.meta.get("style_code", []), np.float32)
    code = np.asarray(style_code, np.float32).reshape(-1)
    if own.shape == code.shape and np.allclose(own, code, atol=1e-6):
        return companion
    log.info("the style is not the enrolled subject's own: animating with the first model alone")
    return None


def predict(companion: Companion, audio: np.ndarray, transcript: str | None = None, chunk: int | None = None,
            precision: str = "auto") -> np.ndarray:
    """The companion's displacements ``(T, N, 3)`` for speech ``(S,)`` 16 kHz."""
    windows, _ = audio_to_windows(audio, companion.feat, transcript, width=companion.ck.model.config.audio.window)
    return generate(companion.ck.model, windows, companion.style, companion.feat.silence, chunk=chunk,
                    precision=precision)


def average(first: np.ndarray, second: np.ndarray) -> np.ndarray:
    """The mean of two predictions ``(T, N, 3)``; when their featurizers framed the audio one frame
    apart, the shorter length."""
    frames = min(len(first), len(second))
    return (0.5 * (first[:frames] + second[:frames])).astype(np.float32)
