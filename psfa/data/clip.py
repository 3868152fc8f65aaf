"""A clip: one sentence of one subject, audio and aligned facial motion."""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import numpy as np

from psfa.audio.frames import FPS
from psfa.audio.transcript import normalise_transcript

#: Audio sample rate of every clip (mono).
SAMPLE_RATE = 16000

_ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,127}$")


def check_id(value: str, what: str) -> str:
    """Subject and sentence ids become file names: allow letters, digits, ``_ . -`` only."""
    if not _ID_RE.match(value):
        raise ValueError(f"{what} {value!r} must match {_ID_RE.pattern}")
    return value


@dataclass
class Clip:
    """One recording of one sentence.

    Attributes:
        subject: subject id (a file-name-safe string).
        sentence: sentence id, unique within the subject.
        transcript: what is said ("" when unknown).
        audio: ``(S,)`` float32 mono at :data:`SAMPLE_RATE`.
        displacements: ``(T, N, 3)`` float32 in mm at :data:`FPS`, from the subject's identity mesh.
        topology: topology name (e.g. ``"mediapipe468"``).
        source: where it came from (``"synthetic"``, a video path, ``"vocaset"`` ...).
        identity: optional ``(N, 3)`` float32 identity mesh in mm.
        meta: free JSON-serialisable extras (style parameters, tracking confidence ...).
    """

    subject: str
    sentence: str
    transcript: str
    audio: np.ndarray
    displacements: np.ndarray
    topology: str
    source: str = ""
    identity: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_id(self.subject, "subject id")
        check_id(self.sentence, "sentence id")
        self.audio = np.ascontiguousarray(self.audio, dtype=np.float32).reshape(-1)
        self.displacements = np.ascontiguousarray(self.displacements, dtype=np.float32)
        if self.displacements.ndim != 3 or self.displacements.shape[2] != 3:
            raise ValueError(f"displacements must be (T, N, 3), got {self.displacements.shape}")
        if not np.isfinite(self.displacements).all() or not np.isfinite(self.audio).all():
            raise ValueError(f"clip {self.clip_id} holds NaN or infinite values")
        if self.identity is not None:
            self.identity = np.asarray(self.identity, dtype=np.float32)

    @property
    def clip_id(self) -> str:
        return f"{self.subject}__{self.sentence}"

    @property
    def num_frames(self) -> int:
        return int(self.displacements.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.displacements.shape[1])

    @property
    def seconds(self) -> float:
        return self.num_frames / FPS

    @property
    def normalised_transcript(self) -> str:
        return normalise_transcript(self.transcript)


def resample_motion(motion: np.ndarray, src_fps: float, dst_fps: float = FPS, num_frames: int | None = None) -> np.ndarray:
    """Linearly resample ``(T, ...)`` motion from ``src_fps`` to ``dst_fps``.

    Frame k of the output lies at time k / dst_fps; times past the last input frame repeat it.
    ``num_frames`` defaults to ``floor(T * dst_fps / src_fps)`` (at least one frame).
    """
    motion = np.asarray(motion)
    t_in = motion.shape[0]
    if t_in == 0:
        raise ValueError("cannot resample an empty motion")
    n = num_frames if num_frames is not None else max(1, int(np.floor(t_in * dst_fps / src_fps + 1e-6)))
    pos = np.arange(n) * (src_fps / dst_fps)
    lo = np.clip(np.floor(pos).astype(np.int64), 0, t_in - 1)
    hi = np.clip(lo + 1, 0, t_in - 1)
    w = (pos - lo).clip(0.0, 1.0).reshape((-1,) + (1,) * (motion.ndim - 1))
    out = motion[lo] * (1.0 - w) + motion[hi] * w
    return out.astype(motion.dtype if np.issubdtype(motion.dtype, np.floating) else np.float32)
