"""``psfa bench quality`` / ``speed`` at the smallest size: they run and write well-formed results.

No thresholds: the figures of a 2-step training run mean nothing; the files and their shape do.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from psfa.cli import main


def _png(path: Path) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path


@pytest.mark.slow  # ~27 s: the whole speed suite on the tiny network (make test runs it, not the inner loop)
def test_speed_tiny(tmp_path, settings_env):
    out = tmp_path / "speed"
    assert main(["bench", "speed", "--tiny", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    net = res["network"]["tiny"]
    for key in ("network_rtf", "network_rtf_fp32", "network_rtf_bf16", "end_to_end_rtf", "flops_per_frame",
                "achieved_to_peak", "chunked_vs_naive_gain"):
        assert isinstance(net[key], float) and net[key] > 0, key
    assert net["precision"] in ("fp32", "bf16") and set(net["batch_sweep_rtf"]) == {"fp32", "bf16"}
    assert res["machine"]["cores"] >= 1 and res["peak_matmul_flops"] > 0 and res["peak_matmul_flops_bf16"] > 0
    err = res["precision_error"]  # bf16 vs fp32 on the shipped base model: small next to the motion
    assert 0 < err["lip_mean_abs_diff_mm"] < 0.05 * err["lip_motion_mean_mm"]
    report = (out / "report.md").read_text()
    assert "FLOPs per output frame" in report and "Machine:" in report
    _png(out / res["files"]["rtf"])


def test_quality_tiny_synthetic(tmp_path, settings_env, monkeypatch):
    monkeypatch.setenv("PSFA_BENCH_WORK", str(tmp_path / "work"))
    out = tmp_path / "quality"
    rc = main(["bench", "quality", "--tiny", "--no-real", "--variants", "full,style-embedding,baseline",
               "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    var = res["synthetic"]["variants"]
    assert list(var) == ["full", "style-embedding", "baseline"]
    for name, d in var.items():
        assert d["avd_l_mm"] > 0 and d["avd_f_mm"] > 0 and d["frames"] > 0, name
        assert d["mixing"]["pairs"] > 0
    assert var["full"]["swap"]["avd_l"] > 0 and var["baseline"]["swap"] is None
    assert 0.0 <= var["full"]["style_id_accuracy"] <= 1.0
    report = (out / "report.md").read_text()
    assert "| `full` |" in report and "Paper ordering" in report
    for name in res["files"].values():
        _png(out / name)


@pytest.mark.slow  # ~19 s: two seeds of the synthetic protocol, three variants trained each
def test_swap_two_seeds(tmp_path, settings_env):
    out = tmp_path / "swap"
    rc = main(["bench", "swap", "--seeds", "0,1", "--steps", "2", "--out", str(out), "--work", str(tmp_path / "w")])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    swap = res["style_swap_0002_steps"]
    assert swap["protocol"]["seeds"] == [0, 1]
    for v in ("full", "naive-style-encoder", "no-two-pass"):
        assert len(swap[v]["swap_audio_mm_per_seed"]) == 2 and swap[v]["swap_audio_mm"] > 0, v
        assert swap[v]["swap_audio_mm"] == round(sum(swap[v]["swap_audio_mm_per_seed"]) / 2, 4)
    assert 0 <= swap["naive-style-encoder"]["seeds_full_better"] <= 2
    assert "seeds where full is lower" in (out / "report.md").read_text()


def test_swap_bad_seeds_is_one_line_error(tmp_path, capsys):
    assert main(["bench", "swap", "--seeds", "a,b", "--out", str(tmp_path)]) != 0
    assert "--seeds must be comma-separated integers" in capsys.readouterr().err


def _recording_from_synthetic(root: Path):
    """A 'tracked' recording: four generated sentences back to back (a stand-in for a video)."""
    from psfa.data.synth import make_corpus
    from psfa.tracking.recording import Recording

    corpus = make_corpus(root / "person-src", subjects=1, sentences=4, seed=3)
    audio, motion, words, t0 = [], [], [], 0.0
    gap = np.zeros(8000, np.float32)  # 0.5 s pause between sentences = 12.5 frames; use 0.48 s
    gap = gap[: int(0.48 * 16000)]
    for info in corpus.infos:
        clip = corpus.load(info.id)
        ws = clip.meta["words"]
        for k, (w, a) in enumerate(ws):
            end = ws[k + 1][1] if k + 1 < len(ws) else clip.seconds
            words.append((str(w), t0 + float(a), t0 + float(end)))
        audio += [clip.audio, gap]
        motion += [clip.displacements, np.repeat(clip.displacements[-1:], 12, axis=0)]
        t0 += clip.seconds + 0.48
        identity = clip.identity
    disp = np.concatenate(motion)
    rec = Recording(audio=np.concatenate(audio)[: len(disp) * 640], displacements=disp, identity=identity,
                    head_pose=np.repeat(np.eye(4, dtype=np.float32)[None], len(disp), 0),
                    confidence=np.ones(len(disp), np.float32), transcript=" ".join(w for w, _, _ in words),
                    topology=corpus.topology, source="person.mp4", words=words)
    return rec.save(root / "person-rec"), rec.seconds


def test_quality_tiny_person(tmp_path, settings_env):
    from psfa.bench.config import real_config
    from psfa.bench.quality import run_quality
    from psfa.bench.real import Person, Source
    from psfa.data.synth import make_corpus

    rec_dir, seconds = _recording_from_synthetic(tmp_path)
    aux = make_corpus(tmp_path / "aux", subjects=2, sentences=2, seed=1)
    cut = round(seconds * 0.6, 1)
    person = Person("Test Person", [Source(rec_dir, 0.0, cut)], [Source(rec_dir, cut, None)])
    res = run_quality(tmp_path / "out", tmp_path / "work", None, real_config("tiny", ("full",)), [person],
                      aux=[aux.root])
    p = res["real"]["persons"][0]
    assert p["variants"]["full"]["avd_l_mm"] > 0
    assert p["bilabial_segments"] > 0 and p["closure_threshold"]["threshold_mm"] is not None
    assert p["variants"]["full"]["closure"]["segments"] == p["bilabial_segments"]
    out = tmp_path / "out"
    assert json.loads((out / "results.json").read_text())["real"]["persons"][0]["name"] == "Test Person"
    assert "### Test Person" in (out / "report.md").read_text()
    _png(out / p["files"]["lip_gap"])
    _png(out / res["files"]["real_avd_l"])
