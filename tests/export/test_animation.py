"""Animation validation and the NPZ round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from psfa.errors import UserError
from psfa.export import write
from psfa.export.animation import Animation, AnimationError
from psfa.topology import Topology


def test_npz_round_trip(jaw_animation: Animation, tmp_path: Path) -> None:
    paths = write(jaw_animation, "npz", tmp_path / "a.npz")
    assert paths == [tmp_path / "a.npz"]
    back = Animation.load_npz(paths[0])
    np.testing.assert_array_equal(back.displacements, jaw_animation.displacements)
    np.testing.assert_array_equal(back.identity, jaw_animation.identity)
    np.testing.assert_array_equal(back.triangles, jaw_animation.triangles)
    np.testing.assert_array_equal(back.audio, jaw_animation.audio)
    assert (back.fps, back.topology, back.sample_rate) == (25.0, "mediapipe468", 16000)
    assert back.displacements.dtype == np.float32
    with np.load(paths[0], allow_pickle=False) as z:
        assert int(z["audio_length"]) == len(jaw_animation.audio)


def test_npz_without_audio(jaw_animation: Animation, tmp_path: Path) -> None:
    anim = jaw_animation.with_audio(None, 16000)
    back = Animation.load_npz(anim.save_npz(tmp_path / "noaudio.npz"))
    assert back.audio is None and back.num_frames == anim.num_frames


def test_from_topology_uses_template(topology: Topology) -> None:
    anim = Animation.from_topology(np.zeros((3, topology.num_vertices, 3)), topology)
    np.testing.assert_allclose(anim.vertices(0), topology.template)
    assert anim.vertices().shape == (3, topology.num_vertices, 3)
    assert anim.seconds == anim.duration == pytest.approx(3 / 25)


@pytest.mark.parametrize(
    ("shape", "message"),
    [((10, 468), "(T, N, 3)"), ((10, 468, 2), "(T, N, 3)"), ((0, 468, 3), "(T, N, 3)"), ((10, 467, 3), "467")],
)
def test_bad_shapes_are_rejected(topology: Topology, shape: tuple[int, ...], message: str) -> None:
    with pytest.raises(AnimationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        Animation.from_topology(np.zeros(shape, np.float32), topology)


def test_nan_is_rejected(topology: Topology) -> None:
    d = np.zeros((4, topology.num_vertices, 3), np.float32)
    d[2, 10, 1] = np.nan
    with pytest.raises(AnimationError, match="1 NaN"):
        Animation.from_topology(d, topology)


def test_mismatched_topology_is_rejected(topology: Topology) -> None:
    n = 100
    tri = np.array([[0, 1, 2]])
    with pytest.raises(AnimationError, match="mediapipe468.*468 vertices.*100"):
        Animation(np.zeros((2, n, 3)), np.zeros((n, 3)), tri, topology="mediapipe468")
    with pytest.raises(AnimationError, match=r"identity must be \(468, 3\)"):
        Animation(np.zeros((2, 468, 3)), np.zeros((400, 3)), topology.triangles)
    with pytest.raises(AnimationError, match="triangle indices"):
        Animation(np.zeros((2, n, 3)), np.zeros((n, 3)), np.array([[0, 1, 100]]), topology="custom")
    with pytest.raises(AnimationError, match="audio must be mono"):
        Animation.from_topology(np.zeros((2, 468, 3)), topology, audio=np.zeros((10, 2)))


def test_animation_error_is_a_user_error() -> None:
    assert issubclass(AnimationError, UserError) and issubclass(AnimationError, ValueError)


def test_load_rejects_foreign_files(tmp_path: Path) -> None:
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(AnimationError, match="cannot read"):
        Animation.load_npz(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(AnimationError, match="missing displacements"):
        Animation.load_npz(tmp_path / "other.npz")
    np.savez(tmp_path / "pickled.npz", displacements=np.array([object()]), identity=np.zeros((1, 3)),
             triangles=np.zeros((1, 3), int))
    with pytest.raises(AnimationError, match="cannot read"):
        Animation.load_npz(tmp_path / "pickled.npz")
    with pytest.raises(AnimationError, match="no such file"):
        Animation.load_npz(tmp_path / "absent.npz")


def test_unknown_format(jaw_animation: Animation, tmp_path: Path) -> None:
    with pytest.raises(AnimationError, match="unknown export format"):
        write(jaw_animation, "fbx", tmp_path / "x.fbx")
