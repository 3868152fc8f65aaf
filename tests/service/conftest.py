"""API fixtures: an app on a fresh data dir, two tenants with keys and an admin key."""

from __future__ import annotations

from pathlib import Path

import pytest
from svc_api import Api, make_api


@pytest.fixture()
def api(settings_env: Path) -> Api:
    a = make_api(settings_env, enroll_min_seconds=1.0, enroll_max_seconds=8.0, animate_max_seconds=8.0,
                 max_upload_mb=2)
    yield a
    a.client.close()
    a.app.state.registry.dispose()


@pytest.fixture(scope="session")
def media(tmp_path_factory) -> dict[str, Path]:
    from svc_media import make_video, make_wav

    d = tmp_path_factory.mktemp("media")
    out = {
        "ok_video": make_video(d / "ok.mp4", 3.0),
        "silent_video": make_video(d / "silent.mp4", 3.0, audio=False),
        "short_video": make_video(d / "short.mp4", 0.5),
        "long_video": make_video(d / "long.mp4", 9.0, size=32),
        "wav": make_wav(d / "speech.wav", 2.0),
        "long_wav": make_wav(d / "long.wav", 9.0),
    }
    (d / "notes.txt").write_text("hello, this is not a video\n" * 10)
    out["text"] = d / "notes.txt"
    corrupt = bytearray(out["ok_video"].read_bytes()[:64]) + bytes(4000)
    (d / "corrupt.mp4").write_bytes(bytes(corrupt))
    out["corrupt_video"] = d / "corrupt.mp4"
    (d / "big.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(3 * 1024 * 1024))
    out["big"] = d / "big.mp4"
    return out


@pytest.fixture(scope="session")
def s3_server(tmp_path_factory):
    """moto's S3 server (HTTP on a loopback port) for the session; tests make their own buckets."""
    from svc_procs import MotoS3

    server = MotoS3(tmp_path_factory.mktemp("moto") / "moto.log").start()
    yield server
    server.stop()


@pytest.fixture(scope="session")
def short_clip(shared_data, tmp_path_factory) -> Path:
    """The first 22 s of v_tedlieu_01 (stream copy; tracking wants 20 s): the cheapest real enrollment."""
    import subprocess

    import imageio_ffmpeg

    out = tmp_path_factory.mktemp("clips") / "tedlieu_22s.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-loglevel", "error", "-i",
                    str(shared_data / "videos" / "v_tedlieu_01.mp4"), "-t", "22", "-c", "copy", str(out)], check=True)
    return out
