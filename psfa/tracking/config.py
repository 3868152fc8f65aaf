"""Tracking configuration (one typed dataclass; callers relax limits, e.g. benchmarks on short clips)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class TrackConfig:
    """Knobs of :func:`psfa.tracking.track`.

    Attributes:
        min_seconds / max_seconds: accepted video duration (enrollment defaults: 20 s to 180 s).
        fps: output motion frame rate (the paper's 25 fps).
        sample_rate: output audio rate (16 kHz mono).
        topology: topology name; only ``mediapipe468`` can be tracked.
        min_tracked_fraction: below this fraction of frames with a face the video is refused ("no-face").
        max_second_face_fraction: a second face in more than this fraction of the checked frames is
            refused ("multiple-faces").
        face_check_interval_s: how often a separate 2-face pass looks for a second face. 0 runs the
            video-mode tracker itself with ``max_num_faces=2`` on every frame (about 3x slower, measured).
        min_face_px: median interpupillary distance in pixels below which the face is "too small"
            (20 px, a face about 50 px wide: smaller faces still track but lose lip amplitude, measured).
        min_detection_confidence / min_tracking_confidence: passed to MediaPipe Face Mesh.
        max_interp_gap_s: untracked gaps up to this length are interpolated; longer ones are held
            (confidence 0) and :meth:`Recording.to_clips` cuts them out.
        smoothing: temporal smoothing preset, see :mod:`psfa.tracking.smoothing`.
        av_offset_s: extra audio delay in seconds (positive: the voice comes later than the picture).
        asr: transcribe the audio with pocketsphinx (for same-sentence pairing).
        max_long_side: frames whose long side exceeds this are downscaled before the face mesh (0: never).
        warmup_passes: extra face-mesh passes over the frame where the face is (re)acquired, so the
            region of interest settles (see :mod:`psfa.tracking.landmarks`).
        end_s: track only the first ``end_s`` seconds (None: all); the duration limits then apply
            to the trimmed length (for tests and benchmarks on part of a clip).
    """

    min_seconds: float = 20.0
    max_seconds: float = 180.0
    fps: float = 25.0
    sample_rate: int = 16000
    topology: str = "mediapipe468"
    min_tracked_fraction: float = 0.5
    max_second_face_fraction: float = 0.2
    face_check_interval_s: float = 1.0
    min_face_px: float = 20.0
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    max_interp_gap_s: float = 0.5
    smoothing: str = "default"
    av_offset_s: float = 0.0
    asr: bool = False
    max_long_side: int = 0
    warmup_passes: int = 8
    end_s: float | None = None

    def to_dict(self) -> dict:
        return asdict(self)
