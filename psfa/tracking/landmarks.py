"""MediaPipe Face Mesh over a frame stream: per-frame 478 refined landmarks, and a second-face check.

The tracker runs in video mode (``static_image_mode=False``: the previous frame's landmarks give the
next region of interest, detection runs only when the track is lost) with ``refine_landmarks=True``
(landmarks 468-477 are the irises). Looking for a *second* face needs face detection on every frame
once ``max_num_faces=2`` (measured here on 256 px video: 3.5 ms/frame with one face, 9.8 ms with
two), so by default a separate 2-face pass looks at one frame per ``face_check_interval_s``; with an
interval of 0 the tracker itself runs with ``max_num_faces=2`` on every frame.

Warm-up: when the face is (re)acquired, the same frame is processed ``warmup`` more times before its
landmarks are used. Measured on a still photo (docs/benchmarks/tracking.md): without it the region of
interest needs ~5 frames to settle (landmarks move by up to 5 px) and then keeps alternating frame by
frame by ~1 px on the lower face; with 8 warm-up passes both drop to ~0.3 px.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

log = logging.getLogger(__name__)

NUM_REFINED = 478


@dataclass
class FrameLandmarks:
    """Face mesh output for one frame.

    Attributes:
        landmarks: ``(478, 3)`` float32 normalised (x, y image fractions; z relative depth), or None.
        num_faces: faces seen in this frame (None when this frame was not checked for a second face).
    """

    landmarks: np.ndarray | None
    num_faces: int | None


#: one ``NormalizedLandmark`` as MediaPipe serializes it inside a ``NormalizedLandmarkList``: field 1
#: (length-delimited, 15 bytes) holding x, y, z as fields 1-3 (fixed32 floats), nothing else
_LANDMARK_RECORD = np.dtype([("tag", "u1"), ("size", "u1"), ("tx", "u1"), ("x", "<f4"), ("ty", "u1"), ("y", "<f4"),
                             ("tz", "u1"), ("z", "<f4")])


def _to_array(face) -> np.ndarray:
    """``(K, 3)`` float32 normalized landmarks of one face (a ``NormalizedLandmarkList``).

    Read from the message's wire bytes when every landmark is the plain 17-byte x/y/z record (what the
    face mesh writes): 30x faster than reading 3 x 478 attributes in Python; anything else (a
    visibility or presence field, a missing coordinate) takes the attribute path."""
    data = face.SerializeToString()
    n = len(face.landmark)
    if n and len(data) == n * _LANDMARK_RECORD.itemsize:
        rec = np.frombuffer(data, _LANDMARK_RECORD)
        if ((rec["tag"] == 0x0A) & (rec["size"] == 15) & (rec["tx"] == 0x0D) & (rec["ty"] == 0x15)
                & (rec["tz"] == 0x1D)).all():
            return np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    return _to_array_slow(face)


def _to_array_slow(face) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in face.landmark], dtype=np.float32)


def _face_extent(lm: np.ndarray) -> float:
    return float(np.ptp(lm[:468, 0]) * np.ptp(lm[:468, 1]))


class FaceMeshTracker:
    """Stateful video-mode face mesh; use as a context manager and call :meth:`process` per frame."""

    def __init__(self, min_detection_confidence: float = 0.5, min_tracking_confidence: float = 0.5,
                 check_every: int = 25, warmup: int = 8) -> None:
        """``check_every``: run the 2-face check every that many frames (0: track with 2 faces);
        ``warmup``: extra passes over the frame where the face is (re)acquired."""
        import mediapipe as mp

        fm = mp.solutions.face_mesh
        self._check_every = check_every
        self._tracker = fm.FaceMesh(static_image_mode=False, refine_landmarks=True,
                                    max_num_faces=1 if check_every else 2,
                                    min_detection_confidence=min_detection_confidence,
                                    min_tracking_confidence=min_tracking_confidence)
        self._checker = (fm.FaceMesh(static_image_mode=True, refine_landmarks=False, max_num_faces=2,
                                     min_detection_confidence=min_detection_confidence)
                         if check_every else None)
        self._count = 0
        self._warmup = warmup
        self._had_face = False

    def __enter__(self) -> FaceMeshTracker:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._tracker.close()
        if self._checker is not None:
            self._checker.close()

    def process(self, image: np.ndarray) -> FrameLandmarks:
        """``image (H, W, 3)`` uint8 RGB -> landmarks of the largest face (and the face count if checked)."""
        result = self._tracker.process(image)
        if result.multi_face_landmarks and not self._had_face:
            for _ in range(self._warmup):
                result = self._tracker.process(image)
        self._had_face = bool(result.multi_face_landmarks)
        faces = [_to_array(f) for f in (result.multi_face_landmarks or [])]
        num_faces: int | None = None
        if self._checker is None:
            num_faces = len(faces)
        elif self._count % self._check_every == 0:
            check = self._checker.process(image)
            num_faces = len(check.multi_face_landmarks or [])
            num_faces = max(num_faces, len(faces))
        self._count += 1
        if not faces:
            return FrameLandmarks(None, num_faces)
        best = max(faces, key=_face_extent)
        if best.shape[0] != NUM_REFINED:
            raise RuntimeError(f"face mesh returned {best.shape[0]} landmarks, expected {NUM_REFINED}")
        return FrameLandmarks(best, num_faces)
