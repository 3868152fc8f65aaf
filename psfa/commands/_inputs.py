"""Read what the ``render`` and ``export`` commands accept: an animation NPZ or a recording folder."""

from __future__ import annotations

from pathlib import Path

from psfa.export.animation import Animation, AnimationError
from psfa.topology import get_topology
from psfa.tracking.recording import Recording, RecordingError


def load_animation(path: Path | str) -> Animation:
    """An :class:`Animation` from an NPZ written by ``Animation.save_npz`` or from a tracked recording
    folder (``psfa track -o DIR``; its template triangles come from the recording's topology)."""
    path = Path(path)
    if path.is_dir():
        try:
            rec = Recording.load(path)
        except (RecordingError, OSError, KeyError, ValueError) as exc:
            raise AnimationError(f"{path}: not a recording folder ({exc})") from exc
        topo = get_topology(rec.topology)
        return Animation(rec.displacements, rec.identity, topo.triangles, fps=rec.fps, topology=rec.topology,
                         audio=rec.audio, sample_rate=rec.sample_rate)
    return Animation.load_npz(path)
