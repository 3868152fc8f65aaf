"""Fast unit tests of the tracking pieces (no video, no face mesh)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from psfa.tracking import Recording, RecordingError
from psfa.tracking import geometry as geo
from psfa.tracking.asr import chunk_bounds, words_between
from psfa.tracking.segment import SegmentConfig, split_pieces
from psfa.tracking.smoothing import SmoothingConfig, closure_lift_mm, jitter_mm, smooth_motion


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_similarity_fit_recovers_transform_and_ignores_outliers() -> None:
    rng = np.random.default_rng(0)
    ref = rng.standard_normal((60, 3)) * 30
    rots = np.stack([_random_rotation(rng) for _ in range(4)])
    scales = np.array([0.5, 1.0, 1.3, 2.0])
    trans = rng.standard_normal((4, 3)) * 100
    # frames = inverse transform of the reference, so aligning them must give back (s, R, t)
    frames = np.einsum("tji,tkj->tki", rots, (ref[None] - trans[:, None])) / scales[:, None, None]
    s, r, t = geo.similarity_fit(frames, ref, np.ones(60))
    np.testing.assert_allclose(s, scales, rtol=1e-9)
    np.testing.assert_allclose(r, rots, atol=1e-9)
    np.testing.assert_allclose(t, trans, atol=1e-6)
    noisy = frames.copy()
    noisy[:, :5] += 40.0  # five wild vertices
    s2, r2, _, _ = geo.robust_align(noisy, ref, np.arange(60))
    assert np.abs(s2 / scales - 1).max() < 0.02
    assert geo.rotation_angles_deg(np.einsum("tij,tkj->tik", r2, rots)).max() < 1.0


def test_pose_matrices_invert_alignment() -> None:
    rng = np.random.default_rng(1)
    pts = rng.standard_normal((3, 20, 3))
    ref = rng.standard_normal((20, 3))
    s, r, t = geo.similarity_fit(pts, ref, np.ones(20))
    aligned = geo.apply_similarity(pts, s, r, t)
    m = geo.pose_matrices(s, r, t)
    back = np.einsum("tij,tnj->tni", m[:, :3, :3], aligned) + m[:, None, :3, 3]
    np.testing.assert_allclose(back, pts, atol=1e-9)
    np.testing.assert_allclose(geo.orthonormalise_poses(m), m, atol=1e-9)


def test_smoothing_reduces_noise_and_keeps_short_closures() -> None:
    rng = np.random.default_rng(2)
    t = np.arange(250)
    gap = 6.0 + 4.0 * np.sin(2 * np.pi * t / 12.0)  # ~2 Hz opening and closing
    gap[100:103] = 0.0  # a 3-frame bilabial closure
    clean = np.zeros((250, 4, 3))
    clean[:, 0, 1] = gap
    noisy = clean + rng.normal(0, 0.3, clean.shape)
    sm = smooth_motion(noisy, np.array([0]), SmoothingConfig(5, 9, 2))
    assert jitter_mm(sm, np.array([1, 2, 3])) < 0.5 * jitter_mm(noisy, np.array([1, 2, 3]))
    lift = closure_lift_mm(noisy[:, 0, 1], sm[:, 0, 1], closed_mm=1.0)
    assert lift["closures"] >= 1 and lift["mean_lift_mm"] < 1.0
    heavy = smooth_motion(noisy, np.array([0]), SmoothingConfig(13, 13, 2))
    assert closure_lift_mm(noisy[:, 0, 1], heavy[:, 0, 1], closed_mm=1.0)["mean_lift_mm"] > lift["mean_lift_mm"]


def _speech(seconds_on_off: list[tuple[float, bool]], seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    parts = [(0.3 if on else 0.003) * rng.standard_normal(int(s * 16000)) for s, on in seconds_on_off]
    return np.concatenate(parts).astype(np.float32)


def test_split_pieces_cuts_at_pauses_and_gaps() -> None:
    audio = _speech([(0.5, False), (2.0, True), (0.6, False), (3.0, True), (0.3, False), (2.0, True), (0.5, False)])
    frames = int(len(audio) / 640)
    pieces = split_pieces(audio, np.ones(frames))
    # the 0.6 s pause is a sentence break; the 0.3 s one is not needed under 10 s
    assert len(pieces) == 2
    assert abs(pieces[0][0] / 25 - 0.5) < 0.25 and abs(pieces[0][1] / 25 - 2.5) < 0.25
    short = split_pieces(audio, np.ones(frames), config=SegmentConfig(max_seconds=4.0))
    assert len(short) == 3 and all(b - a <= 100 for a, b in short)
    conf = np.ones(frames)
    conf[40:60] = 0.0  # an untracked second inside the first sentence
    cut = split_pieces(audio, conf)
    assert all(not (a < 60 and b > 40) for a, b in cut)


def _recording(frames: int = 200) -> Recording:
    rng = np.random.default_rng(3)
    audio = _speech([(1.5, True), (0.8, False), (frames / 25 - 2.3, True)])
    return Recording(audio=audio, displacements=rng.standard_normal((frames, 468, 3)).astype(np.float32),
                     identity=np.zeros((468, 3)), head_pose=np.tile(np.eye(4), (frames, 1, 1)),
                     confidence=np.ones(frames), transcript="hello there general kenobi",
                     words=[("hello", 0.1, 0.5), ("there", 0.5, 1.4), ("general", 2.4, 3.0), ("kenobi", 3.1, 3.6)],
                     quality={"tracked_fraction": 1.0}, source="my video.mp4")


def test_recording_round_trip_and_clips(tmp_path: Path) -> None:
    rec = _recording()
    rec.save(tmp_path / "r")
    back = Recording.load(tmp_path / "r")
    for key in ("audio", "displacements", "identity", "head_pose", "confidence"):
        np.testing.assert_array_equal(getattr(back, key), getattr(rec, key))
    assert back.words == rec.words and back.source == "my video.mp4" and back.quality == rec.quality
    clips = back.to_clips("subj")
    assert [c.sentence for c in clips] == ["my_video-000", "my_video-001"]
    assert clips[0].transcript == "hello there" and clips[1].transcript == "general kenobi"
    assert all(c.topology == "mediapipe468" and c.identity is not None for c in clips)


def test_recording_validates(tmp_path: Path) -> None:
    rec = _recording(100)
    with pytest.raises(RecordingError):
        Recording(audio=rec.audio, displacements=rec.displacements, identity=np.zeros((10, 3)),
                  head_pose=rec.head_pose, confidence=rec.confidence)
    with pytest.raises(RecordingError):
        Recording.load(tmp_path / "missing")


def test_a_recording_folder_is_one_that_holds_recording_npz(tmp_path: Path) -> None:
    saved = _recording(100).save(tmp_path / "r")
    (tmp_path / "empty").mkdir()
    (tmp_path / "clip.mp4").write_bytes(b"not a folder")
    assert Recording.is_folder(saved) and Recording.is_folder(str(saved))
    assert not any(Recording.is_folder(tmp_path / p) for p in ("empty", "clip.mp4", "missing", "r/recording.npz"))


def test_asr_helpers() -> None:
    words = [("a", 0.0, 0.4), ("b", 0.5, 1.0), ("c", 1.9, 2.2)]
    assert words_between(words, 0.0, 1.5) == "a b" and words_between(words, 1.5, 3.0) == "c"
    audio = _speech([(15.0, True), (0.5, False), (15.0, True), (0.5, False), (15.0, True)])
    bounds = chunk_bounds(audio, 16000, chunk_s=14.0)
    assert bounds[0] == 0 and bounds[-1] == len(audio) and len(bounds) == 4
    for b in bounds[1:-1]:
        assert np.abs(audio[b - 100 : b + 100]).max() < 0.05  # cut inside a pause


def test_landmarks_read_from_wire_bytes_equal_the_attribute_path() -> None:
    """The fast read of a face's landmarks (its serialized bytes) gives exactly the attribute values,
    and a landmark with more fields than x, y, z (visibility) takes the attribute path, same result."""
    from mediapipe.framework.formats import landmark_pb2

    from psfa.tracking.landmarks import _to_array, _to_array_slow

    rng = np.random.default_rng(0)
    face = landmark_pb2.NormalizedLandmarkList()
    for x, y, z in rng.normal(0.5, 0.2, (478, 3)).astype(np.float32):
        face.landmark.add(x=float(x), y=float(y), z=float(z))
    fast = _to_array(face)
    assert fast.shape == (478, 3) and fast.dtype == np.float32
    np.testing.assert_array_equal(fast, _to_array_slow(face))
    face.landmark[7].visibility = 0.9
    np.testing.assert_array_equal(_to_array(face), _to_array_slow(face))
    np.testing.assert_array_equal(_to_array(face), fast)
