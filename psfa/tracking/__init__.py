"""Video -> :class:`Recording`: audio plus aligned per-frame vertex displacements and identity mesh.

``track(video_path, out_dir=None, progress=None, config=None)`` is the entry point; see
docs/tracking.md for the method and the quality report.
"""

from psfa.tracking.config import TrackConfig
from psfa.tracking.pipeline import track
from psfa.tracking.recording import Recording, RecordingError

__all__ = ["Recording", "RecordingError", "TrackConfig", "track"]
