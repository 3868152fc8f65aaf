"""Ground truth: a real face photo warped by known lip motion and head roll (psfa.tracking.synthetic)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tracking_media import speechlike_audio, write_video

from psfa.topology import get_topology
from psfa.tracking import TrackConfig, track
from psfa.tracking.synthetic import warped_astronaut


@pytest.fixture(scope="module")
def warped(tmp_path_factory: pytest.TempPathFactory):
    seq = warped_astronaut(num_frames=50)
    path = write_video(tmp_path_factory.mktemp("warp") / "warped.mp4", seq.frames,
                       audio=speechlike_audio(len(seq.frames) / 25.0))
    return seq, track(path, config=TrackConfig(min_seconds=1.0))


def _expected_camera_mm(seq, t: int) -> np.ndarray:
    """Ground-truth displacement rotated by the head roll, camera axes (x right, y up), mm."""
    a = np.radians(seq.angle_deg[:t])[:, None]
    dx = seq.displacement_px[:t, :, 0] * seq.mm_per_px
    dy = -seq.displacement_px[:t, :, 1] * seq.mm_per_px
    return np.stack([np.cos(a) * dx - np.sin(a) * dy, np.sin(a) * dx + np.cos(a) * dy], axis=-1)


def test_recovers_lip_displacements(warped) -> None:
    seq, rec = warped
    topo = get_topology()
    t = rec.num_frames
    assert t == 50 and rec.quality["tracked_fraction"] == 1.0
    pose = rec.head_pose[:, :3, :3].astype(np.float64)
    cam = np.einsum("tij,tnj->tni", pose, rec.displacements.astype(np.float64))[..., :2]
    exp = _expected_camera_mm(seq, t)
    err = np.linalg.norm(cam - exp, axis=-1)
    lips = topo.regions["lips"]
    # measured: 0.8 mm mean over lip vertices for up to 10 mm of motion
    assert err[:, lips].mean() < 1.2
    assert err[:, topo.regions["face"]].mean() < 1.0
    lower = topo.landmarks["lower_lip_inner"]
    got, want = cam[:, lower, 1], exp[:, lower, 1]
    assert np.corrcoef(got, want)[0, 1] > 0.95
    # MediaPipe's shape prior damps the opening (static detection alone finds ~80% of it); measured 0.74
    ratio = float(got.min() / want.min())
    assert 0.6 < ratio < 1.1
    # identity = the closed-mouth frames: frames without displacement are about zero
    closed = np.abs(exp[:, lower, 1]) < 1e-6
    assert np.abs(cam[closed][:, lips]).mean() < 0.6


def test_head_pose_is_removed(warped) -> None:
    seq, rec = warped
    topo = get_topology()
    stable = topo.regions["stable"]
    # the head rolls by up to 8 degrees: a forehead 60 mm from the nose moves ~8 mm on screen,
    # but in the identity frame the stable vertices stay put
    assert np.sqrt((rec.displacements[:, stable] ** 2).mean()) < 0.4
    cam = rec.camera_vertices()
    assert np.abs(cam[:, stable] - cam[:1, stable]).max() > 4.0
    pose = rec.head_pose[:, :3, :3].astype(np.float64)
    rot = pose / np.cbrt(np.linalg.det(pose))[:, None, None]
    rel = np.einsum("tij,kj->tik", rot, rot[0])
    roll = np.degrees(np.arctan2(rel[:, 1, 0], rel[:, 0, 0]))
    assert np.abs(roll - (seq.angle_deg[: rec.num_frames] - seq.angle_deg[0])).max() < 1.5  # measured 0.7


def test_still_photo_jitter(tmp_path: Path) -> None:
    seq = warped_astronaut(num_frames=40, still=True)
    rec = track(write_video(tmp_path / "still.mp4", seq.frames, audio=speechlike_audio(1.6)),
                config=TrackConfig(min_seconds=1.0))
    # nothing moves: every vertex's displacement is tracking noise
    assert np.abs(rec.displacements).max() < 0.6  # measured 0.21 (3.7 before the warm-up passes)
    assert rec.quality["jitter_stable_mm"]["smoothed"] < 0.02  # measured 0.003
