"""MP4 output: streams, frame count, duration, audio alignment, modes, bad input."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

from psfa.errors import UserError
from psfa.export.animation import Animation
from psfa.render import render_mp4

SIZE = 192


def _probe(path: Path) -> dict:
    with av.open(str(path)) as c:
        v = c.streams.video[0]
        a = c.streams.audio[0] if c.streams.audio else None
        info = {"vcodec": v.codec_context.name, "pix_fmt": v.codec_context.format.name,
                "size": (v.codec_context.width, v.codec_context.height),
                "duration": c.duration / 1e6, "acodec": a.codec_context.name if a else None}
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    info["frames"] = frames
    return info


def _audio(path: Path) -> tuple[np.ndarray, int]:
    with av.open(str(path)) as c:
        chunks = [f.to_ndarray().reshape(-1) for f in c.decode(audio=0)]
        return np.concatenate(chunks), c.streams.audio[0].codec_context.sample_rate


@pytest.fixture(scope="module")
def shaded_mp4(jaw_animation: Animation, egl: None, tmp_path_factory: pytest.TempPathFactory) -> Path:
    calls: list[float] = []
    out = render_mp4(jaw_animation, tmp_path_factory.mktemp("mp4") / "jaw.mp4", size=SIZE,
                     progress=lambda stage, f: calls.append(f))
    assert calls[-1] == 1.0 and calls == sorted(calls)
    return out


def test_streams_frames_and_duration(shaded_mp4: Path, jaw_animation: Animation) -> None:
    info = _probe(shaded_mp4)
    assert info["vcodec"] == "h264" and info["pix_fmt"] == "yuv420p" and info["acodec"] == "aac"
    assert info["size"] == (SIZE, SIZE)
    assert len(info["frames"]) == jaw_animation.num_frames
    assert abs(info["duration"] - jaw_animation.audio_seconds) <= 1 / jaw_animation.fps


def test_audio_starts_with_frame_zero(shaded_mp4: Path) -> None:
    audio, sr = _audio(shaded_mp4)
    onset = np.flatnonzero(np.abs(audio) > 0.05)[0] / sr
    assert abs(onset - 0.4) < 0.01  # the tone starts at 0.4 s in the source


def test_mouth_moves_only_when_the_jaw_does(shaded_mp4: Path, jaw_animation: Animation) -> None:
    frames = np.asarray(_probe(shaded_mp4)["frames"], dtype=np.int16)
    still = np.abs(frames[1:10] - frames[0]).mean()  # frames 0..9 have zero displacement
    opening = np.linalg.norm(jaw_animation.displacements, axis=(1, 2))
    peak = int(np.argmax(opening))
    mouth = (slice(int(SIZE * 0.62), int(SIZE * 0.78)), slice(int(SIZE * 0.35), int(SIZE * 0.65)))
    forehead = (slice(int(SIZE * 0.12), int(SIZE * 0.25)), slice(int(SIZE * 0.35), int(SIZE * 0.65)))
    moved = np.abs(frames[peak][mouth] - frames[0][mouth]).mean()
    assert still < 0.5  # only codec noise
    assert moved > 8
    assert np.abs(frames[peak][forehead] - frames[0][forehead]).mean() < 1.0


def test_side_by_side_heatmap(jaw_animation: Animation, egl: None, tmp_path: Path) -> None:
    short = Animation(jaw_animation.displacements[8:20], jaw_animation.identity, jaw_animation.triangles,
                      audio=None)
    out = render_mp4(short, tmp_path / "sbs.mp4", mode="side_by_side", size=SIZE,
                     ground_truth=short.displacements * 0.5)
    info = _probe(out)
    assert info["acodec"] is None and len(info["frames"]) == 12
    w, h = info["size"]
    assert h == SIZE and w > 3 * SIZE
    last = info["frames"][2].astype(np.int16)  # source frame 10: the jaw 6 mm open
    heat = last[:, 2 * SIZE:3 * SIZE]
    pred, gt = last[:, :SIZE], last[:, SIZE:2 * SIZE]
    # the error is in the lower face only: the heatmap is brighter there than at the forehead
    lower, upper = heat[int(SIZE * 0.75):int(SIZE * 0.85)], heat[int(SIZE * 0.15):int(SIZE * 0.3)]
    assert lower.mean() > upper.mean() + 20
    assert np.abs(pred - gt).mean() > 0.5  # the two shaded panels differ


def test_wireframe_mode_differs_from_shaded(jaw_animation: Animation, egl: None, tmp_path: Path) -> None:
    short = Animation(jaw_animation.displacements[:3], jaw_animation.identity, jaw_animation.triangles)
    a = _probe(render_mp4(short, tmp_path / "s.mp4", size=SIZE))["frames"][0].astype(np.int16)
    b = _probe(render_mp4(short, tmp_path / "w.mp4", mode="wireframe", size=SIZE))["frames"][0].astype(np.int16)
    assert np.abs(a - b).mean() > 3


def test_bad_render_requests(jaw_animation: Animation, tmp_path: Path) -> None:
    with pytest.raises(UserError, match="unknown render mode"):
        render_mp4(jaw_animation, tmp_path / "x.mp4", mode="cartoon")
    with pytest.raises(UserError, match="needs ground truth"):
        render_mp4(jaw_animation, tmp_path / "x.mp4", mode="side_by_side")
    with pytest.raises(UserError, match="even"):
        render_mp4(jaw_animation, tmp_path / "x.mp4", size=255)
    with pytest.raises(UserError, match="ground truth displacements"):
        render_mp4(jaw_animation, tmp_path / "x.mp4", mode="side_by_side", ground_truth=np.zeros((5, 10, 3)))
    assert not (tmp_path / "x.mp4").exists()
