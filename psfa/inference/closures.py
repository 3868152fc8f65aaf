"""Transcript-guided lip closures: close the mouth on every /p b m/ that the transcript says is there.

Audio alone leaves a third of the bilabial closures open (docs/benchmarks/quality-enroll-anchor: recall
0.65). When the caller knows what is said (a game's dialogue line, a text-to-speech request), forced
alignment (:mod:`psfa.audio.alignment`) finds each /p b m/ in the audio, and the animation is pulled
shut there:

- :class:`ClosureShape` is how this person's face closes the mouth: ``field (N, 3)``, the displacement
  per mm of inner-lip gap (the least-squares slope of the tracked displacements on the tracked gap over
  the enrollment frames, so the jaw and the lips move together as they did in the video), and
  ``closed_mm``, the gap of the person's closed lips (a low percentile of the tracked gap). Both are in
  displacement space: the identity mesh cancels out of the gap's frame-to-frame change.
- :func:`apply_closures` subtracts, on each bilabial frame, ``excess * field`` where ``excess`` is how
  far the predicted gap is above ``closed_mm``; a frame either side gets a quarter of it, so the
  closure is approached and released over 40 ms instead of in one jump (a quarter scored best of 0,
  0.25 and 0.5 in docs/benchmarks/quality-enroll-closures: fewer false closures than a half, the same
  lip error). Frames already closed are untouched.

The gap is the mean vertical upper-minus-lower distance of the central inner-lip vertex pairs
(``centre (K, 2)``, the topology's ``centre_lip_pairs``); it is linear in the displacements, and the
fitted field changes it by exactly 1 mm per unit (the slope of a linear function of the data on itself).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

#: percentile of the enrollment's tracked gap taken as the person's closed-lip gap
CLOSED_PERCENTILE = 5.0
#: share of a closure given to the frame before and the frame after each /p b m/ span
RAMP = 0.25


def displacement_gap(displacements: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """``(..., N, 3)`` displacements -> ``(...)`` their part of the inner-lip gap in mm (linear)."""
    d = np.asarray(displacements, np.float32)
    return (d[..., centre[:, 0], 1] - d[..., centre[:, 1], 1]).mean(axis=-1)


@dataclass(frozen=True)
class ClosureShape:
    """How one face closes its mouth (see the module docstring)."""

    field: np.ndarray
    """``(N, 3)`` mm of displacement per mm of inner-lip gap (opening direction)."""
    closed_mm: float
    """The gap (displacement part) of this face's closed lips."""

    @classmethod
    def fit(cls, displacements: np.ndarray, centre: np.ndarray, keep: np.ndarray | None = None,
            percentile: float = CLOSED_PERCENTILE) -> ClosureShape:
        """From tracked ``displacements (T, N, 3)`` (``keep (T,)``: frames to use, e.g. tracked ones)."""
        d = np.asarray(displacements, np.float32)
        if keep is not None:
            d = d[np.asarray(keep, bool)]
        if len(d) < 10:
            raise ValueError(f"a closure shape needs at least 10 frames, got {len(d)}")
        gap = displacement_gap(d, centre).astype(np.float64)
        g = gap - gap.mean()
        var = float((g * g).sum())
        if var <= 1e-9:
            raise ValueError("the lips never move in these frames: no closure shape")
        field = np.tensordot(g, d - d.mean(axis=0), axes=(0, 0)) / var
        return cls(field.astype(np.float32), float(np.percentile(gap, percentile)))

    def to_dict(self) -> dict:
        """JSON-ready (4 decimals: 0.1 micrometre)."""
        return {"closed_mm": round(self.closed_mm, 4), "field": np.round(self.field, 4).tolist()}

    @classmethod
    def from_dict(cls, data: dict) -> ClosureShape:
        return cls(np.asarray(data["field"], np.float32), float(data["closed_mm"]))


def closure_weights(spans: list[tuple[int, int]], frames: int, ramp: float = RAMP) -> np.ndarray:
    """``(frames,)`` in [0, 1]: 1 on every frame of a span ``[a, b)``, ``ramp`` on the frame either side."""
    w = np.zeros(frames, np.float32)
    for a, b in spans:
        a, b = max(0, int(a)), min(frames, int(b))
        if b <= a:
            continue
        for k in (a - 1, b):
            if 0 <= k < frames:
                w[k] = max(w[k], ramp)
        w[a:b] = 1.0
    return w


def apply_closures(displacements: np.ndarray, spans: list[tuple[int, int]], shape: ClosureShape,
                   centre: np.ndarray, ramp: float = RAMP) -> np.ndarray:
    """``(T, N, 3)`` -> a copy with the lips closed on the frame ``spans`` (see the module docstring)."""
    d = np.array(displacements, np.float32, copy=True)
    w = closure_weights(spans, len(d), ramp)
    excess = np.maximum(displacement_gap(d, centre) - shape.closed_mm, 0.0) * w
    d -= excess[:, None, None] * shape.field[None]
    return d


def self_shape(displacements: np.ndarray, centre: np.ndarray) -> ClosureShape:
    """A closure shape from an animation itself, for a model enrolled before closure shapes were kept:
    the predicted motion's own slope on its gap, closed at the animation's smallest gap."""
    shape = ClosureShape.fit(displacements, centre)
    return ClosureShape(shape.field, float(displacement_gap(displacements, centre).min()))
