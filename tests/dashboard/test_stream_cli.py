"""``psfa stream`` (the reference client) against the real app under uvicorn: vertex and ARKit streams
of real speech, the frames saved and the latency reported."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from test_viewer_browser import SPEECH, subject  # noqa: F401 (the fixture, shared with the viewer tests)

pytestmark = [pytest.mark.integration, pytest.mark.shared_data, pytest.mark.slow]


def _psfa_stream(live, audio, out, *extra) -> dict:
    proc = subprocess.run([sys.executable, "-m", "psfa.cli", "stream", str(audio), "--url", live.url,
                           "--key", live.keys["a"], "--subject", "sub_live", "-o", str(out), "--json", *extra],
                          capture_output=True, text=True, timeout=180, env=live.env)
    assert proc.returncode == 0, proc.stderr + live.log_tail()
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_psfa_stream_saves_vertex_and_arkit_frames(live, subject, shared_data, tmp_path) -> None:  # noqa: F811
    import av

    audio = shared_data / "audio" / SPEECH
    with av.open(str(audio)) as c:
        frames = round(float(c.duration) / 1e6 * 25)
    verts = _psfa_stream(live, audio, tmp_path / "v.npy")
    arkit = _psfa_stream(live, audio, tmp_path / "a.npy", "--output", "arkit")
    v, a = np.load(tmp_path / "v.npy"), np.load(tmp_path / "a.npy")
    assert abs(verts["frames"] - frames) <= 1 and arkit["frames"] == verts["frames"]
    assert v.shape == (verts["frames"], 468, 3) and a.shape == (arkit["frames"], 52)
    assert arkit["output"] == "arkit" and 0.0 <= a.min() and a.max() <= 1.0 and a.max() > 0.05
    assert verts["latency_ms"]["p50"] > 0 and arkit["server"]["frames"] == arkit["frames"]


def test_psfa_stream_refusal_is_one_line_and_exit_2(live, subject, shared_data) -> None:  # noqa: F811
    proc = subprocess.run([sys.executable, "-m", "psfa.cli", "stream", str(shared_data / "audio" / SPEECH),
                           "--url", live.url, "--key", "psfa_not-a-key", "--subject", "sub_live"],
                          capture_output=True, text=True, timeout=60, env=live.env)
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1 and "refused: unauthorized" in proc.stderr
