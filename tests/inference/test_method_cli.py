"""psfa train / style / animate on a tiny synthetic corpus."""

from __future__ import annotations

import json
import wave

import numpy as np

from psfa.cli import main


def test_train_style_animate(tmp_path, capsys):
    from psfa.data.synth import make_corpus

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = tmp_path / "ck"
    assert main(["train", "--preset", "tiny", "--corpus", str(corpus.root), "--max-steps", "2", "--threads", "1",
                 "-o", str(ck)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["steps"] == 2 and (ck / "model.safetensors").is_file()
    clip = corpus.infos[0]
    style = tmp_path / "style.json"
    assert main(["style", str(ck), str(corpus.root), "--clip", clip.id, "-o", str(style)]) == 0
    assert len(json.loads(style.read_text())["style_code"]) == 8
    audio = corpus.load(clip.id).audio
    wav = tmp_path / "a.wav"
    with wave.open(str(wav), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((np.clip(audio, -1, 1) * 32767).astype("<i2").tobytes())
    npz = tmp_path / "out.npz"
    assert main(["animate", str(wav), "--model", str(ck), "--style", str(style), "-o", str(npz)]) == 0
    from psfa.export.animation import Animation

    anim = Animation.load_npz(npz)
    assert anim.displacements.shape == (int(len(audio) / 640), 468, 3)
    capsys.readouterr()
    said = tmp_path / "said.txt"
    said.write_text(clip.transcript)
    assert main(["animate", str(wav), "--model", str(ck), "--style", str(style), "--transcript", f"@{said}",
                 "-o", str(npz)]) == 0
    closures = json.loads(capsys.readouterr().out)["closures"]
    assert any(c in clip.transcript.lower() for c in "pbm"), clip.transcript
    assert closures["shape"] == "animation" and closures["segments"] >= 1  # a model not enrolled: its own motion
    assert main(["animate", str(wav), "--model", str(ck), "--transcript", f"@{tmp_path / 'nope.txt'}",
                 "-o", str(npz)]) == 2
    assert "--transcript" in capsys.readouterr().err
    assert main(["style", str(tmp_path / "missing"), str(corpus.root), "-o", str(style)]) == 2
    assert "not a folder" in capsys.readouterr().err
    assert main(["train", "--preset", "nope", "--corpus", str(corpus.root), "-o", str(ck)]) == 2


def test_train_with_another_featurizer(tmp_path, capsys):
    """--featurizer trains on those features and the checkpoint says so (animate then uses them)."""
    from psfa.data.synth import make_corpus
    from psfa.training.checkpoint import load_checkpoint

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = tmp_path / "ck"
    assert main(["train", "--preset", "tiny", "--featurizer", "logmel+phones", "--corpus", str(corpus.root),
                 "--max-steps", "1", "--threads", "1", "-o", str(ck)]) == 0
    loaded = load_checkpoint(ck)
    assert loaded.featurizer == "logmel+phones"
    assert loaded.model.config.audio.feature_dim > 40  # log-mel (40) plus the phone classes
    # fine-tuning it (as enroll fine-tunes the base) keeps its features, whatever the preset names
    tuned = tmp_path / "tuned"
    assert main(["train", "--preset", "tiny", "--init", str(ck), "--corpus", str(corpus.root), "--max-steps", "1",
                 "--threads", "1", "-o", str(tuned)]) == 0
    assert load_checkpoint(tuned).featurizer == "logmel+phones"
    capsys.readouterr()
    assert main(["train", "--preset", "tiny", "--featurizer", "nope", "--corpus", str(corpus.root),
                 "-o", str(tmp_path / "ck2")]) == 2
    err = capsys.readouterr().err
    assert "unknown featurizer 'nope'" in err and len(err.strip().splitlines()) == 1


def test_train_with_a_wider_audio_window(tmp_path, capsys):
    """--audio-window trains a network on wider windows; fine-tuning keeps that width and animate and the
    enroll job's metrics cut windows of the model's width (a 16-frame window would be refused)."""
    from psfa.data.synth import make_corpus
    from psfa.pipeline import animate
    from psfa.training.checkpoint import load_checkpoint

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = tmp_path / "ck"
    assert main(["train", "--preset", "tiny", "--audio-window", "24", "--corpus", str(corpus.root),
                 "--max-steps", "1", "--threads", "1", "-o", str(ck)]) == 0
    assert load_checkpoint(ck).model.config.audio.window == 24
    tuned = tmp_path / "tuned"
    assert main(["train", "--preset", "tiny", "--init", str(ck), "--corpus", str(corpus.root), "--max-steps", "1",
                 "--threads", "1", "-o", str(tuned)]) == 0
    assert load_checkpoint(tuned).model.config.audio.window == 24
    audio = corpus.load(corpus.infos[0].id).audio
    anim = animate(audio, tuned, np.zeros(8, np.float32))
    assert anim.displacements.shape == (int(len(audio) / 640), 468, 3)
    capsys.readouterr()
    for bad in ("7", "0"):
        assert main(["train", "--preset", "tiny", "--audio-window", bad, "--corpus", str(corpus.root),
                     "-o", str(tmp_path / "ck2")]) == 2
        assert "--audio-window" in capsys.readouterr().err
    assert main(["train", "--preset", "tiny", "--init", str(ck), "--audio-window", "16", "--corpus",
                 str(corpus.root), "-o", str(tmp_path / "ck3")]) == 2
    assert "keeps its base's window" in capsys.readouterr().err


def test_train_repeat_counts_per_corpus(tmp_path, capsys):
    from psfa.data.synth import make_corpus

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = tmp_path / "ck"
    assert main(["train", "--preset", "tiny", "--corpus", str(corpus.root), "--repeat", "1", "--repeat", "2",
                 "-o", str(ck)]) == 2
    assert "--repeat takes one count" in capsys.readouterr().err
    assert main(["train", "--preset", "tiny", "--corpus", str(corpus.root), "--repeat", "2", "--max-steps", "1",
                 "--threads", "1", "-o", str(ck)]) == 0
    assert json.loads((ck / "config.json").read_text())["train"]["corpus_repeats"] == [2]


def test_train_loss_weight_overrides(tmp_path, capsys):
    from psfa.data.synth import make_corpus

    corpus = make_corpus(tmp_path / "corpus", subjects=2, sentences=2, seed=4)
    ck = tmp_path / "ck"
    assert main(["train", "--preset", "tiny", "--corpus", str(corpus.root), "--lip-weight", "-1", "-o", str(ck)]) == 2
    assert "take a weight of 0 or more" in capsys.readouterr().err
    assert not ck.exists()
    assert main(["train", "--preset", "tiny", "--corpus", str(corpus.root), "--lip-weight", "25",
                 "--closure-weight", "5", "--max-steps", "1", "--threads", "1", "-o", str(ck)]) == 0
    motion = json.loads((ck / "config.json").read_text())["train"]["motion"]
    assert motion["lip_weight"] == 25.0 and motion["closure_weight"] == 5.0
    assert motion["motion_weight"] == 5.0  # the preset's other weights stay
