"""``add_videos`` (what ``psfa corpus add`` calls) and the ``psfa track`` command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from psfa.cli import main
from psfa.data import Corpus
from psfa.tracking import Recording
from psfa.tracking.corpus import add_videos

pytestmark = [pytest.mark.shared_data, pytest.mark.slow]


def test_add_videos_with_transcripts(shared_data: Path, tmp_path: Path) -> None:
    stages = []
    infos = add_videos(tmp_path / "aux", [shared_data / "videos" / "v_aoc_01.mp4"],
                       progress=lambda stage, f: stages.append((stage, f)))
    assert infos and all(i.subject == "v_aoc_01" for i in infos)
    corpus = Corpus(tmp_path / "aux")
    assert corpus.topology == "mediapipe468" and len(corpus) == len(infos)
    clip = corpus.load(infos[0].id)
    assert clip.displacements.shape[1:] == (468, 3) and clip.identity is not None
    assert 1.2 <= clip.seconds <= 10.0
    assert len(" ".join(i.transcript for i in infos).split()) >= 5  # ~8 s of speech
    assert stages[-1] == ("done", 1.0) and all(0.0 <= f <= 1.0 for _, f in stages)
    fractions = [f for _, f in stages]
    assert fractions == sorted(fractions)


def test_track_command(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "rec"
    assert main(["track", str(shared_data / "videos" / "v_may_01.mp4"), "-o", str(out), "--min-seconds", "1", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["tracked_fraction"] > 0.95
    meta = json.loads((out / "meta.json").read_text())
    assert meta["quality"] == report and meta["topology"] == "mediapipe468"
    rec = Recording.load(out)
    assert rec.num_frames == report["frames"] and np.isfinite(rec.displacements).all()
    # the enrollment default refuses a 5 s clip with a one-line error and exit code 2
    assert main(["track", str(shared_data / "videos" / "v_may_01.mp4"), "-o", str(tmp_path / "x")]) == 2
    assert "at least 20 s" in capsys.readouterr().err


def test_corpus_add_command(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    aux = tmp_path / "aux"
    assert main(["corpus", "add", str(aux), str(shared_data / "videos" / "v_may_01.mp4"), "--subject", "may"]) == 0
    assert "added" in capsys.readouterr().out
    corpus = Corpus(aux)
    assert corpus.subjects == ["may"] and len(corpus) >= 1
    assert main(["corpus", "add", str(aux), str(tmp_path / "missing.mp4")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert len(Corpus(aux)) == len(corpus)  # nothing stored was lost
