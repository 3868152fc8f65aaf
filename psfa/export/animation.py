"""The animation every output is made from: an identity mesh plus per-frame displacements.

An :class:`Animation` validates itself on construction (shapes, finite values, triangle indices,
vertex count of a built-in topology), so a bad array fails early with a message that names it.
NPZ files hold plain arrays only and load with ``allow_pickle=False``.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.errors import UserError
from psfa.topology import Topology, TopologyError, get_topology
from psfa.topology.mediapipe import NAME as MEDIAPIPE
from psfa.topology.mediapipe import NUM_VERTICES as MEDIAPIPE_VERTICES

#: Version of the NPZ layout written by :meth:`Animation.save_npz`.
NPZ_FORMAT_VERSION = 1


class AnimationError(UserError, ValueError):
    """An animation (or a file claiming to be one) is malformed."""

    code = "invalid-animation"


def _builtin_vertex_count(topology: str) -> int | None:
    """Vertex count of a built-in topology known without building it, else ``None``."""
    return MEDIAPIPE_VERTICES if topology == MEDIAPIPE else None


def _check_finite(array: np.ndarray, what: str) -> None:
    if not np.isfinite(array).all():
        bad = int(np.size(array) - np.isfinite(array).sum())
        raise AnimationError(f"{what} contains {bad} NaN or infinite value(s)")


@dataclass
class Animation:
    """A facial animation on a fixed-connectivity mesh.

    Attributes:
        displacements: ``(T, N, 3)`` float32, mm, per-frame offsets from ``identity``.
        identity: ``(N, 3)`` float32, mm, the subject's neutral mesh.
        triangles: ``(F, 3)`` int64 vertex indices (counter-clockwise seen from the camera).
        fps: frame rate of ``displacements`` (25.0 for the method).
        topology: name of the topology (e.g. ``"mediapipe468"``).
        audio: ``(S,)`` float32 mono in [-1, 1], or ``None``.
        sample_rate: sample rate of ``audio`` in Hz.
        info: how it was made, for the caller (e.g. ``{"closures": {"segments": 12, ...}}``); not exported.
    """

    displacements: np.ndarray
    identity: np.ndarray
    triangles: np.ndarray
    fps: float = 25.0
    topology: str = "mediapipe468"
    audio: np.ndarray | None = None
    sample_rate: int = 16000
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        d = np.asarray(self.displacements)
        if d.ndim != 3 or d.shape[2] != 3 or d.shape[0] == 0 or d.shape[1] == 0:
            raise AnimationError(f"displacements must be (T, N, 3) with T, N > 0, got shape {d.shape}")
        if not np.issubdtype(d.dtype, np.number):
            raise AnimationError(f"displacements must be numeric, got dtype {d.dtype}")
        self.displacements = np.ascontiguousarray(d, dtype=np.float32)
        _check_finite(self.displacements, "displacements")
        n = self.num_vertices

        ident = np.asarray(self.identity)
        if ident.shape != (n, 3):
            raise AnimationError(f"identity must be ({n}, 3) to match the displacements, got shape {ident.shape}")
        self.identity = np.ascontiguousarray(ident, dtype=np.float32)
        _check_finite(self.identity, "identity")

        tri = np.asarray(self.triangles)
        if tri.ndim != 2 or tri.shape[1] != 3 or tri.shape[0] == 0 or not np.issubdtype(tri.dtype, np.integer):
            raise AnimationError(f"triangles must be a non-empty integer (F, 3) array, got {tri.dtype} {tri.shape}")
        if tri.min() < 0 or tri.max() >= n:
            raise AnimationError(f"triangle indices must lie in [0, {n - 1}], got [{tri.min()}, {tri.max()}]")
        self.triangles = np.ascontiguousarray(tri, dtype=np.int64)

        self.topology = str(self.topology)
        expected = _builtin_vertex_count(self.topology)
        if expected is not None and expected != n:
            raise AnimationError(f"topology {self.topology!r} has {expected} vertices, the displacements have {n}")

        self.fps = float(self.fps)
        if not np.isfinite(self.fps) or self.fps <= 0:
            raise AnimationError(f"fps must be positive, got {self.fps}")
        self.sample_rate = int(self.sample_rate)
        if self.sample_rate <= 0:
            raise AnimationError(f"sample_rate must be positive, got {self.sample_rate}")
        if self.audio is not None:
            a = np.asarray(self.audio)
            if a.ndim != 1:
                raise AnimationError(f"audio must be mono (S,), got shape {a.shape}")
            self.audio = np.ascontiguousarray(a, dtype=np.float32)
            _check_finite(self.audio, "audio")

    # ------------------------------------------------------------------ construction

    @classmethod
    def from_topology(cls, displacements: np.ndarray, topology: Topology | str, identity: np.ndarray | None = None,
                      audio: np.ndarray | None = None, sample_rate: int = 16000, fps: float = 25.0) -> Animation:
        """Build an animation on a topology (its template is the identity unless one is given).

        Args:
            displacements: ``(T, N, 3)`` mm.
            topology: a :class:`~psfa.topology.Topology` or a name for :func:`psfa.topology.get_topology`.
            identity: ``(N, 3)`` mm; defaults to the topology's template.
        """
        topo = get_topology(topology) if isinstance(topology, str) else topology
        d = np.asarray(displacements)
        if d.ndim != 3 or d.shape[2] != 3:
            raise AnimationError(f"displacements must be (T, N, 3), got shape {d.shape}")
        try:
            topo.check_vertices(d, "displacements")
        except TopologyError as exc:
            raise AnimationError(str(exc)) from exc
        ident = topo.template if identity is None else identity
        return cls(displacements=d, identity=ident, triangles=topo.triangles, fps=fps, topology=topo.name,
                   audio=audio, sample_rate=sample_rate)

    # ------------------------------------------------------------------ properties

    @property
    def num_frames(self) -> int:
        return int(self.displacements.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.displacements.shape[1])

    @property
    def seconds(self) -> float:
        """Duration of the motion, ``T / fps``."""
        return self.num_frames / self.fps

    @property
    def duration(self) -> float:
        """Same as :attr:`seconds` (``T / fps``)."""
        return self.seconds

    @property
    def audio_seconds(self) -> float | None:
        return None if self.audio is None else len(self.audio) / self.sample_rate

    def vertices(self, frame: int | slice | None = None) -> np.ndarray:
        """Absolute positions ``identity + displacements``: ``(N, 3)`` for one frame, else ``(T', N, 3)``."""
        d = self.displacements if frame is None else self.displacements[frame]
        return d + self.identity

    def with_audio(self, audio: np.ndarray | None, sample_rate: int) -> Animation:
        """A copy sharing the arrays, with other audio."""
        return Animation(self.displacements, self.identity, self.triangles, self.fps, self.topology, audio, sample_rate)

    # ------------------------------------------------------------------ NPZ

    def save_npz(self, path: Path | str, compressed: bool = False) -> Path:
        """Write the animation as NPZ (plain arrays; audio only when present). Returns the path.

        Stored, not deflated, by default: float32 motion and audio shrink by ~7% at ~50x the time
        (0.15 s instead of 3 ms for 10 s of animation), which was a quarter of a short animation's
        latency in the service; ``compressed=True`` deflates (``np.load`` reads both)."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(NPZ_FORMAT_VERSION, dtype=np.int32),
            "displacements": self.displacements,
            "identity": self.identity,
            "triangles": self.triangles,
            "fps": np.array(self.fps, dtype=np.float64),
            "topology": np.array(self.topology),
            "sample_rate": np.array(self.sample_rate, dtype=np.int64),
            "audio_length": np.array(-1 if self.audio is None else len(self.audio), dtype=np.int64),
        }
        if self.audio is not None:
            arrays["audio"] = self.audio
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "wb") as f:  # a file object keeps numpy from appending ".npz"
            (np.savez_compressed if compressed else np.savez)(f, **arrays)
        return path

    @classmethod
    def load_npz(cls, path: Path | str) -> Animation:
        """Read an NPZ written by :meth:`save_npz` (or any NPZ with the same keys); never unpickles."""
        path = Path(path)
        if not path.is_file():
            raise AnimationError(f"{path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as z:
                files = set(z.files)
                missing = [k for k in ("displacements", "identity", "triangles") if k not in files]
                if missing:
                    raise AnimationError(f"{path}: not an animation NPZ (missing {', '.join(missing)})")
                version = int(z["format_version"]) if "format_version" in files else NPZ_FORMAT_VERSION
                if version > NPZ_FORMAT_VERSION:
                    raise AnimationError(f"{path}: NPZ format {version} is newer than this psfa ({NPZ_FORMAT_VERSION})")
                audio = z["audio"] if "audio" in files else None
                if audio is not None and "audio_length" in files and int(z["audio_length"]) != len(audio):
                    raise AnimationError(f"{path}: audio_length does not match the stored audio")
                return cls(
                    displacements=z["displacements"],
                    identity=z["identity"],
                    triangles=z["triangles"],
                    fps=float(z["fps"]) if "fps" in files else 25.0,
                    topology=str(z["topology"]) if "topology" in files else "mediapipe468",
                    audio=audio,
                    sample_rate=int(z["sample_rate"]) if "sample_rate" in files else 16000,
                )
        except AnimationError:
            raise
        except (ValueError, OSError, KeyError, zipfile.BadZipFile) as exc:  # zip errors, pickled object arrays, bad members
            raise AnimationError(f"{path}: cannot read animation NPZ ({exc})") from exc
