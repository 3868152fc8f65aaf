"""Variable frame rate and audio/video start offsets are handled on one clock."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tracking_media import speechlike_audio, write_video

from psfa.tracking import TrackConfig, track
from psfa.tracking.media import probe
from psfa.tracking.synthetic import warped_astronaut


@pytest.fixture(scope="module")
def face_frames() -> np.ndarray:
    return warped_astronaut(num_frames=40, still=True, upscale=1).frames


def test_variable_frame_rate(face_frames: np.ndarray, tmp_path: Path) -> None:
    steps = np.where(np.arange(40) % 2 == 0, 0.030, 0.060)  # 33 fps and 17 fps alternating
    times = np.concatenate([[0.0], np.cumsum(steps[:-1])])
    p = write_video(tmp_path / "vfr.mp4", face_frames, fps=25.0, audio=speechlike_audio(2.0), times=times)
    rec = track(p, config=TrackConfig(min_seconds=1.0))
    q = rec.quality
    assert q["variable_frame_rate"] and q["source_frames"] == 40
    assert abs(q["duration_s"] - (times[-1] + 0.03)) < 0.05  # the median step closes the last frame
    assert rec.num_frames == int(q["duration_s"] * 25 + 1e-6)
    assert (rec.confidence > 0).all() and np.abs(rec.displacements).max() < 1.0


def test_audio_starting_late_is_padded(face_frames: np.ndarray, tmp_path: Path) -> None:
    audio = speechlike_audio(1.1) + 0.05
    p = write_video(tmp_path / "late.mp4", face_frames, audio=audio, audio_start_s=0.5)
    info = probe(p)
    assert info.audio_start_s is not None and info.audio_start_s - info.video_start_s > 0.4
    rec = track(p, config=TrackConfig(min_seconds=1.0))
    first = int(np.flatnonzero(np.abs(rec.audio) > 0.02)[0]) / 16000
    # silence until the audio stream starts; PyAV's muxer writes no edit list for the AAC encoder's
    # 1024-sample priming, so the stream here starts 64 ms early (0.436 s)
    assert 0.40 < first < 0.56
    assert len(rec.audio) == rec.num_frames * 640


@pytest.mark.parametrize("degrees", [90, -90])
def test_sideways_phone_video_is_turned_upright(face_frames: np.ndarray, tmp_path: Path, degrees: int) -> None:
    # stored turned by -degrees; the display matrix says: turn by +degrees to show it
    stored = [np.ascontiguousarray(np.rot90(f, k=-degrees // 90)) for f in face_frames[:30]]
    p = write_video(tmp_path / "phone.mp4", stored, audio=speechlike_audio(1.2), display_rotation=degrees)
    rec = track(p, config=TrackConfig(min_seconds=1.0))
    assert rec.quality["tracked_fraction"] == 1.0
    pose = rec.head_pose[0, :3, :3].astype(np.float64)
    up = pose @ np.array([0.0, 1.0, 0.0])  # the face's up axis in camera space (y up)
    assert up[1] > 0.9 * np.linalg.norm(up)  # upright, not lying on its side
