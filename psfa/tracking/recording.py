"""A tracked recording: audio, aligned motion, identity, head pose, confidence and a quality report.

On disk (a folder)::

    recording.npz   audio (S,) float32, displacements (T, N, 3) float32, identity (N, 3) float32,
                    head_pose (T, 4, 4) float32, confidence (T,) float32
    meta.json       format, topology, fps, sample_rate, source, transcript, words, quality report
"""

from __future__ import annotations

import io
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.data.clip import FPS, SAMPLE_RATE, Clip
from psfa.files import atomic_write_bytes, atomic_write_json
from psfa.tracking.asr import words_between
from psfa.tracking.segment import SegmentConfig, split_pieces

FORMAT_VERSION = 1
_ARRAYS = ("audio", "displacements", "identity", "head_pose", "confidence")


class RecordingError(ValueError):
    """A recording folder is missing or malformed."""


def safe_stem(name: str) -> str:
    """A file-name-safe id from a path stem (letters, digits, ``_ . -``)."""
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(name).stem).strip("._-")
    return (stem or "rec")[:100]


@dataclass
class Recording:
    """One tracked video.

    Attributes:
        audio: ``(S,)`` float32 mono at 16 kHz, sample 0 at the time of motion frame 0.
        displacements: ``(T, N, 3)`` float32 mm at 25 fps, ``vertices_t = identity + displacements[t]``
            in the identity frame (head pose removed).
        identity: ``(N, 3)`` float32 mm, the subject's neutral (closed-mouth) mesh.
        head_pose: ``(T, 4, 4)`` identity -> camera (mm) per frame: ``camera = head_pose[t] @ [v, 1]``;
            the 3x3 block is a rotation times the weak-perspective scale (about 1).
        confidence: ``(T,)`` in [0, 1]; 0 where the face was not tracked (long gaps, held values).
        transcript: ASR text ("" when not transcribed); ``words``: ``(word, start_s, end_s)``.
        quality: the quality report (see docs/tracking.md).
        topology: topology name; ``source``: the video's file name.
    """

    audio: np.ndarray
    displacements: np.ndarray
    identity: np.ndarray
    head_pose: np.ndarray
    confidence: np.ndarray
    transcript: str = ""
    quality: dict = field(default_factory=dict)
    topology: str = "mediapipe468"
    source: str = ""
    words: list[tuple[str, float, float]] = field(default_factory=list)
    fps: float = FPS
    sample_rate: int = SAMPLE_RATE

    def __post_init__(self) -> None:
        self.audio = np.ascontiguousarray(self.audio, np.float32).reshape(-1)
        self.displacements = np.ascontiguousarray(self.displacements, np.float32)
        self.identity = np.ascontiguousarray(self.identity, np.float32)
        self.head_pose = np.ascontiguousarray(self.head_pose, np.float32)
        self.confidence = np.ascontiguousarray(self.confidence, np.float32).reshape(-1)
        t = self.displacements.shape[0]
        if self.displacements.ndim != 3 or self.displacements.shape[2] != 3:
            raise RecordingError(f"displacements must be (T, N, 3), got {self.displacements.shape}")
        if self.identity.shape != self.displacements.shape[1:]:
            raise RecordingError(f"identity {self.identity.shape} does not match displacements {self.displacements.shape}")
        if self.head_pose.shape != (t, 4, 4) or self.confidence.shape != (t,):
            raise RecordingError("head_pose must be (T, 4, 4) and confidence (T,)")
        self.words = [(str(w), float(a), float(b)) for w, a, b in self.words]

    @property
    def num_frames(self) -> int:
        return int(self.displacements.shape[0])

    @property
    def seconds(self) -> float:
        return self.num_frames / self.fps

    def vertices(self) -> np.ndarray:
        """``(T, N, 3)`` aligned meshes, identity + displacements."""
        return self.identity[None] + self.displacements

    def camera_vertices(self) -> np.ndarray:
        """``(T, N, 3)`` meshes with the head pose put back (camera space, mm)."""
        v = self.vertices().astype(np.float64)
        m = self.head_pose.astype(np.float64)
        return (np.einsum("tij,tnj->tni", m[:, :3, :3], v) + m[:, None, :3, 3]).astype(np.float32)

    # Persistence --------------------------------------------------------------------------------
    @staticmethod
    def is_folder(path: Path | str) -> bool:
        """Whether ``path`` is a recording folder (:meth:`save`'s: it holds ``recording.npz``)."""
        path = Path(path)
        return path.is_dir() and (path / "recording.npz").is_file()

    def save(self, directory: Path | str) -> Path:
        """Write ``recording.npz`` and ``meta.json`` into ``directory`` (created); returns it."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        np.savez(buf, **{k: getattr(self, k) for k in _ARRAYS})
        atomic_write_bytes(directory / "recording.npz", buf.getvalue())
        atomic_write_json(directory / "meta.json", {
            "format": FORMAT_VERSION, "topology": self.topology, "fps": self.fps,
            "sample_rate": self.sample_rate, "source": self.source, "transcript": self.transcript,
            "words": [list(w) for w in self.words], "quality": self.quality,
        })
        return directory

    @classmethod
    def load(cls, directory: Path | str) -> Recording:
        directory = Path(directory)
        try:
            meta = json.loads((directory / "meta.json").read_text())
            with np.load(directory / "recording.npz", allow_pickle=False) as z:
                arrays = {k: z[k] for k in _ARRAYS}
        except (OSError, KeyError, ValueError) as exc:
            raise RecordingError(f"{directory} is not a readable recording: {exc}") from exc
        if meta.get("format") != FORMAT_VERSION:
            raise RecordingError(f"{directory}: unsupported recording format {meta.get('format')!r}")
        return cls(**arrays, transcript=meta.get("transcript", ""), quality=meta.get("quality", {}),
                   topology=meta["topology"], source=meta.get("source", ""),
                   words=[tuple(w) for w in meta.get("words", [])], fps=float(meta.get("fps", FPS)),
                   sample_rate=int(meta.get("sample_rate", SAMPLE_RATE)))

    # Clips --------------------------------------------------------------------------------------
    def to_clips(self, subject_id: str, max_seconds: float = 10.0, min_seconds: float = 1.2,
                 name: str | None = None) -> list[Clip]:
        """Split at speech pauses into sentence-like clips (see :mod:`psfa.tracking.segment`).

        Sentence ids are ``<name>-<k:03d>`` with ``name`` defaulting to the source video's stem, so
        re-running on the same video gives the same ids. Each clip carries its slice of the audio,
        the motion, the identity, the ASR words it contains and, in ``meta``, its start/end time.
        """
        if self.fps != FPS or self.sample_rate != SAMPLE_RATE:
            raise RecordingError("clips need 25 fps motion and 16 kHz audio")
        pieces = split_pieces(self.audio, self.confidence, self.fps, self.sample_rate,
                              SegmentConfig(max_seconds=max_seconds, min_seconds=min_seconds))
        base = safe_stem(name or self.source or "rec")
        hop = self.sample_rate / self.fps
        clips = []
        for k, (a, b) in enumerate(pieces):
            start_s, end_s = a / self.fps, b / self.fps
            clips.append(Clip(
                subject=subject_id, sentence=f"{base}-{k:03d}",
                transcript=words_between(self.words, start_s, end_s),
                audio=self.audio[int(round(a * hop)) : int(round(b * hop))],
                displacements=self.displacements[a:b], topology=self.topology, source=self.source,
                identity=self.identity,
                meta={"start_s": start_s, "end_s": end_s, "recording": self.source,
                      "confidence": float(self.confidence[a:b].mean())},
            ))
        return clips
