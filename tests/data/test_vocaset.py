from __future__ import annotations

import pickle
import wave

import numpy as np
import pytest

from psfa.data.vocaset import load_vocaset, safe_load_pickle

N = 5023


def _write_release(root, rng) -> dict:
    """A tiny VOCASET in the release layout: 2 subjects x 2 sequences, 60 fps, 22 kHz int16 audio."""
    root.mkdir()
    subjects = ["FaceTalk_170725_00137_TA", "FaceTalk_170728_03272_TA"]
    templates = {s: rng.normal(0, 0.05, (N, 3)).astype(np.float32) for s in subjects}
    rows, index, audio, truth = [], {}, {}, {}
    for s in subjects:
        index[s], audio[s] = {}, {}
        for q, seconds in (("sentence01", 1.0), ("sentence02", 1.5)):
            frames = int(seconds * 60)
            t = np.arange(frames) / 60.0
            # the jaw vertex 0 moves 1 cm * sin: a motion we can follow after resampling
            disp = np.zeros((frames, N, 3), np.float32)
            disp[:, 0, 1] = 0.01 * np.sin(2 * np.pi * t)
            start = len(rows)
            rows.extend(templates[s][None] + disp)
            index[s][q] = {k + 1: start + k for k in range(frames)}  # 1-based frame numbers
            sr = 22000
            audio[s][q] = {"audio": (0.3 * np.sin(2 * np.pi * 300 * np.arange(int(seconds * sr)) / sr) * 32767).astype(np.int16),
                           "sample_rate": sr}
            truth[(s, q)] = frames
    np.save(root / "data_verts.npy", np.stack(rows).astype(np.float32))
    for name, obj in (("templates.pkl", templates), ("subj_seq_to_idx.pkl", index), ("raw_audio_fixed.pkl", audio)):
        with open(root / name, "wb") as f:
            pickle.dump(obj, f, protocol=2)
    return truth


def test_vocaset_release_layout(tmp_path) -> None:
    truth = _write_release(tmp_path / "voca", np.random.default_rng(0))
    corpus = load_vocaset(tmp_path / "voca", tmp_path / "corpus", same_name_same_sentence=True)
    assert corpus.topology == "flame5023" and len(corpus) == 4 and len(corpus.subjects) == 2
    for (subject, sentence), frames_60 in truth.items():  # every sequence, resampled 60 -> 25 fps
        assert corpus.load(f"{subject}__{sentence}").num_frames == frames_60 * 25 // 60  # whole 25 fps frames
    clip = corpus.load("FaceTalk_170725_00137_TA__sentence02")
    assert clip.displacements.shape == (int(1.5 * 25), N, 3)  # 60 -> 25 fps
    t = np.arange(clip.num_frames) / 25.0
    assert np.allclose(clip.displacements[:, 0, 1], 10.0 * np.sin(2 * np.pi * t), atol=0.15)  # mm
    assert np.abs(clip.displacements[:, 1:]).max() < 1e-3  # template subtracted
    assert clip.audio.size == clip.num_frames * 640
    assert clip.transcript == "vocaset sentence02"
    from psfa.data.pairing import count_pairs

    assert count_pairs(corpus) == (2, 2)


def test_vocaset_per_sequence_layout_and_transcripts(tmp_path) -> None:
    root = tmp_path / "ff"
    (root / "vertices_npy").mkdir(parents=True)
    (root / "wav").mkdir()
    tmpl = {"subjA": np.zeros((N, 3), np.float32)}
    with open(root / "templates.pkl", "wb") as f:
        pickle.dump(tmpl, f)
    np.save(root / "vertices_npy" / "subjA_sentence07.npy", np.full((120, N * 3), 0.002, np.float32))
    with wave.open(str(root / "wav" / "subjA_sentence07.wav"), "wb") as w:
        w.setnchannels(1), w.setsampwidth(2), w.setframerate(16000)
        w.writeframes(np.zeros(32000, "<i2").tobytes())
    (tmp_path / "t.tsv").write_text("subjA\tsentence07\tShe had your dark suit.\n")
    corpus = load_vocaset(root, tmp_path / "c", transcripts=tmp_path / "t.tsv")
    clip = corpus.load("subjA__sentence07")
    assert clip.num_frames == 50 and np.allclose(clip.displacements, 2.0)
    assert clip.transcript == "She had your dark suit."


def test_unsafe_pickles_are_refused(tmp_path) -> None:
    class Evil:
        def __reduce__(self):
            return (print, ("owned",))

    with open(tmp_path / "evil.pkl", "wb") as f:
        pickle.dump({"a": Evil()}, f)
    with pytest.raises(pickle.UnpicklingError, match="refusing"):
        safe_load_pickle(tmp_path / "evil.pkl")
