"""Bad inputs are refused with stable error codes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import skimage.data
from tracking_media import speechlike_audio, write_video

from psfa.errors import InputMediaError
from psfa.tracking import TrackConfig, track

SHORT = TrackConfig(min_seconds=1.0)


def _code(path: Path, config: TrackConfig = SHORT) -> str:
    with pytest.raises(InputMediaError) as info:
        track(path, config=config)
    return info.value.code


def test_text_file_named_mp4(tmp_path: Path) -> None:
    p = tmp_path / "notes.mp4"
    p.write_text("this is not a video\n" * 20)
    assert _code(p) == "not-a-video"


def test_missing_file(tmp_path: Path) -> None:
    assert _code(tmp_path / "nope.mp4") == "not-a-video"


def test_audio_only_file(tmp_path: Path) -> None:
    import av

    p = tmp_path / "voice.m4a"
    audio = speechlike_audio(2.0)
    with av.open(str(p), "w") as out:
        s = out.add_stream("aac", rate=16000)
        s.layout = "mono"
        fr = av.AudioFrame.from_ndarray((audio * 32767).astype(np.int16)[None], format="s16", layout="mono")
        fr.sample_rate = 16000
        for pkt in list(s.encode(fr)) + list(s.encode(None)):
            out.mux(pkt)
    assert _code(p) == "not-a-video"


def test_video_without_audio(tmp_path: Path) -> None:
    frames = [np.full((64, 64, 3), 100, np.uint8)] * 30
    assert _code(write_video(tmp_path / "mute.mp4", frames)) == "no-audio"


def test_duration_limits(tmp_path: Path) -> None:
    frames = [np.full((64, 64, 3), 100, np.uint8)] * 50
    p = write_video(tmp_path / "two_seconds.mp4", frames, audio=speechlike_audio(2.0))
    assert _code(p, TrackConfig()) == "too-short"  # enrollment default: 20 s
    assert _code(p, TrackConfig(min_seconds=0.5, max_seconds=1.0)) == "too-long"


@pytest.mark.shared_data
def test_grid_clip_is_too_short(shared_data: Path) -> None:
    with pytest.raises(InputMediaError) as info:
        track(shared_data / "videos" / "v_grid_bbaf2n.mpg")
    assert info.value.code == "too-short" and "3.0 s" in str(info.value)


def test_video_without_a_face(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [(rng.random((96, 128, 3)) * 255).astype(np.uint8) for _ in range(40)]
    assert _code(write_video(tmp_path / "noise.mp4", frames, audio=speechlike_audio(1.6))) == "no-face"


def _face_crop() -> np.ndarray:
    return skimage.data.astronaut()[0:256, 96:352]


def test_two_faces(tmp_path: Path) -> None:
    face = _face_crop()
    frame = np.concatenate([face, face[:, ::-1]], axis=1)
    p = write_video(tmp_path / "two.mp4", [frame] * 30, audio=speechlike_audio(1.2))
    assert _code(p, TrackConfig(min_seconds=1.0, face_check_interval_s=0.2)) == "multiple-faces"


def test_face_too_small(tmp_path: Path) -> None:
    p = write_video(tmp_path / "one.mp4", [_face_crop()] * 30, audio=speechlike_audio(1.2))
    # the astronaut's eyes are ~45 px apart here: demand more than that
    assert _code(p, TrackConfig(min_seconds=1.0, min_face_px=80.0)) == "face-too-small"
    rec = track(p, config=TrackConfig(min_seconds=1.0))
    assert rec.quality["tracked_fraction"] == 1.0 and rec.quality["second_face_fraction"] == 0.0


def test_tiny_face_is_refused_by_default(tmp_path: Path) -> None:
    import cv2

    small = cv2.resize(_face_crop(), (64, 64), interpolation=cv2.INTER_AREA)  # ~11 px between the eyes
    frame = np.full((192, 192, 3), 128, np.uint8)
    frame[40:104, 60:124] = small
    p = write_video(tmp_path / "tiny.mp4", [frame] * 30, audio=speechlike_audio(1.2))
    with pytest.raises(InputMediaError) as info:
        track(p, config=SHORT)
    assert info.value.code == "face-too-small" and "px between the eyes" in str(info.value)
