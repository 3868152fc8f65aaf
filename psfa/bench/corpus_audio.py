"""Benchmark of the data layer: corpus synthesis, feature extraction, phone alignment, DTW pairing.

``run(out_dir, quick)`` measures, with medians over repeats:

- wall time to synthesise the default 12-subject x 40-sentence corpus (quick: 3 x 6);
- log-mel extraction time for 1 minute of audio (target < 2 s);
- pocketsphinx forced phone alignment and ASR cost (real-time factors) on about 1 minute of
  espeak-ng speech, and the /p b m/ onset error against espeak-ng's own timings;
- DTW alignment time per pair, and how close DTW-paired targets come to the exact style-swap ground
  truth of the synthetic generator (lip-region mean vertex error, mm);
- PairSampler throughput (batches of 16 pairs per second).

Writes ``corpus_audio.json`` into ``out_dir`` and returns the same dict.
"""

from __future__ import annotations

import json
import logging
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from psfa.audio.decode import load_audio, resample_audio
from psfa.audio.espeak import Voice, synth_many
from psfa.audio.features import LogMel
from psfa.audio.phones import Phones
from psfa.bench.machine import describe, load_after
from psfa.bench.report import write_results
from psfa.data.corpus import Corpus
from psfa.data.dtw import video_time_map, warp
from psfa.data.features import corpus_features
from psfa.data.sampler import PairSampler
from psfa.data.sentences import SENTENCES
from psfa.data.synth import SynthConfig, corpus_subjects, restyle, synthesize_corpus
from psfa.topology import get_topology

log = logging.getLogger(__name__)


def _median_time(fn, repeats: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def bench_synthesis(work: Path, quick: bool) -> dict:
    get_topology()  # built once per process; not part of the corpus time
    cfg = SynthConfig(subjects=3, sentences=6) if quick else SynthConfig()
    repeats = 1 if quick else 3
    runs = []
    corpus = None
    for k in range(repeats):
        t0 = time.perf_counter()
        corpus = synthesize_corpus(work / f"synth{k}", cfg)
        runs.append(time.perf_counter() - t0)
    assert corpus is not None  # repeats >= 1
    return {"subjects": cfg.subjects, "sentences": cfg.sentences, "clips": len(corpus),
            "audio_minutes": round(corpus.minutes, 2), "seconds_median": round(statistics.median(runs), 2),
            "seconds_runs": [round(r, 2) for r in runs], "target_seconds": 120, "corpus": str(corpus.root)}


def _minute_of_speech(quick: bool):
    texts = list(SENTENCES[: 6 if quick else 24])
    utts = synth_many([(t, Voice("en-us+m3", rate=165)) for t in texts])
    return texts, utts, [resample_audio(u.audio, u.sample_rate) for u in utts]


def bench_features(quick: bool, speech) -> dict:
    texts, utts, audios = speech
    rng = np.random.default_rng(0)
    minute = (0.05 * rng.normal(size=60 * 16000)).astype(np.float32)
    lm = LogMel()
    t_logmel, feats = _median_time(lambda: lm(minute), 3 if quick else 7)
    seconds = sum(a.size for a in audios) / 16000.0
    ph = Phones()
    ph.align(audios[0], texts[0])  # load the decoder outside the timing
    t0 = time.perf_counter()
    alignments = [ph.align(a, t) for a, t in zip(audios, texts)]
    t_align = time.perf_counter() - t0
    errors: list[float] = []
    for utt, al in zip(utts, alignments):
        ours = [s for n, s, _ in al if n in ("P", "B", "M")]
        truth = [p.start for p in utt.phonemes if p.name in ("p", "b", "m")]
        if len(ours) == len(truth):
            errors.extend(abs(a - b) for a, b in zip(ours, truth))
    n_asr = 2 if quick else 4
    ph.recognise(audios[0][:16000])
    t0 = time.perf_counter()
    for a in audios[:n_asr]:
        ph(a)
    t_asr = time.perf_counter() - t0
    asr_seconds = sum(a.size for a in audios[:n_asr]) / 16000.0
    return {
        "logmel_seconds_per_minute": round(t_logmel, 4), "logmel_target_seconds": 2.0,
        "logmel_frames": int(feats.shape[0]),
        "align_audio_seconds": round(seconds, 1), "align_seconds": round(t_align, 2),
        "align_real_time_factor": round(t_align / seconds, 3),
        "align_bilabial_onset_error_ms_median": round(1000 * float(np.median(errors)), 1) if errors else None,
        "align_bilabial_onset_error_ms_p90": round(1000 * float(np.percentile(errors, 90)), 1) if errors else None,
        "align_bilabials_compared": len(errors),
        "asr_plus_align_real_time_factor": round(t_asr / asr_seconds, 3),
    }


def bench_pairing(corpus_root: Path, quick: bool) -> dict:
    corpus = Corpus(corpus_root)
    lm = LogMel()
    t0 = time.perf_counter()
    for info in corpus.infos:
        corpus_features(corpus, info.id, lm)
    t_feats = time.perf_counter() - t0
    sampler = PairSampler([corpus], lm, batch_pairs=16, seed=0)
    ks = list(sampler.peers)[: 20 if quick else 100]
    fa = [sampler.features(k) for k in ks]
    t0 = time.perf_counter()
    for k, f in zip(ks, fa):
        d = sampler.peers[k][0]
        video_time_map(f, sampler.features(d), sampler.refs[k].frames, sampler.refs[d].frames)
    t_dtw = (time.perf_counter() - t0) / len(ks)
    # DTW-paired targets against the exact swap ground truth
    lips = get_topology().regions["lips"]
    subjects = corpus_subjects(corpus)
    rng = np.random.default_rng(0)
    err_target, err_input, err_same = [], [], []
    for k in ks:
        d = sampler.peers[k][int(rng.integers(len(sampler.peers[k])))]
        a_to_b, _ = sampler.alignments.maps(sampler.refs[k], sampler.refs[d])
        clip = corpus.load(sampler.refs[k].id)
        truth = restyle(clip, subjects[sampler.refs[d].subject].style)
        target = warp(sampler.motion(d), a_to_b)
        err_target.append(float(np.linalg.norm(target - truth, axis=-1)[:, lips].mean()))
        err_input.append(float(np.linalg.norm(clip.displacements - truth, axis=-1)[:, lips].mean()))
        naive = sampler.motion(d)[np.clip(np.arange(clip.num_frames), 0, sampler.refs[d].frames - 1)]
        err_same.append(float(np.linalg.norm(naive - truth, axis=-1)[:, lips].mean()))
    batches = 3 if quick else 10
    it = iter(sampler)
    next(it)  # warm the caches
    t0 = time.perf_counter()
    for _ in range(batches):
        next(it)
    t_batch = (time.perf_counter() - t0) / batches
    return {
        "features_seconds_all_clips": round(t_feats, 2), "dtw_ms_per_pair": round(1000 * t_dtw, 2),
        "pairs_evaluated": len(ks),
        "swap_target_lip_error_mm_median": round(statistics.median(err_target), 3),
        "unaligned_partner_lip_error_mm_median": round(statistics.median(err_same), 3),
        "own_motion_lip_error_mm_median": round(statistics.median(err_input), 3),
        "sampler_batches_per_second": round(1.0 / t_batch, 2), "sampler_batch_pairs": 16,
        "windows_per_epoch": len(sampler.windows), "batches_per_epoch": len(sampler),
    }


def _shared_data() -> Path | None:
    root = Path(os.environ.get("PSFA_SHARED_DATA", Path(__file__).resolve().parents[3] / "shared" / "data"))
    return root if (root / "MANIFEST.tsv").is_file() else None


#: Real English speech clips of ../shared/data used for the domain-gap figure (clean ones).
REAL_SPEECH = ("audio/a_en_jfk.flac", "audio/a_en_ljspeech_LJ001-0001.wav", "audio/a_en_ljspeech_LJ001-0003.wav",
               "audio/a_en_voca_test_sentence.wav", "audio/a_en_codetalker_man.wav",
               "audio/a_en_hdtf_RD_Radio31_000.wav", "audio/a_en_clean_narrative.wav")


def bench_domain_gap(corpus_root: Path, quick: bool) -> dict:
    """How far espeak-ng log-mel frames are from real speech: per-band effect sizes.

    For each mel band, |mean_synthetic - mean_real| / pooled std over speech frames (frames above the
    silence level); also the same figure between two halves of the real clips as a reference, and
    the share of frames where the phones featurizer's output is speech (non-SIL) on real clips.
    """
    root = _shared_data()
    if root is None:
        return {"status": "skipped", "reason": "../shared/data not found (set PSFA_SHARED_DATA)"}
    lm = LogMel()
    corpus = Corpus(corpus_root)
    synth = np.concatenate([corpus_features(corpus, i.id, lm) for i in corpus.infos[: 40 if quick else 200]])
    real_parts = [lm(load_audio(root / rel)) for rel in REAL_SPEECH if (root / rel).is_file()]
    real = np.concatenate(real_parts)

    def speech(x: np.ndarray) -> np.ndarray:
        return x[x.mean(1) > lm.silence[0] + 0.3]

    def effect(a: np.ndarray, b: np.ndarray) -> float:
        pooled = np.sqrt(0.5 * (a.var(0) + b.var(0))) + 1e-6
        return float(np.median(np.abs(a.mean(0) - b.mean(0)) / pooled))

    s, r = speech(synth), speech(real)
    half = len(real_parts) // 2
    r1, r2 = speech(np.concatenate(real_parts[:half])), speech(np.concatenate(real_parts[half:]))
    # separability: a linear discriminant trained on some clips, tested on others (balanced accuracy)
    synth_clips = [speech(corpus_features(corpus, i.id, lm)) for i in corpus.infos[: 40 if quick else 200]]
    s_train, s_test = np.concatenate(synth_clips[0::2]), np.concatenate(synth_clips[1::2])
    real_sp = [speech(x) for x in real_parts]
    r_train, r_test = np.concatenate(real_sp[0::2]), np.concatenate(real_sp[1::2])
    mu0, mu1 = s_train.mean(0), r_train.mean(0)
    cov = 0.5 * (np.cov(s_train.T) + np.cov(r_train.T)) + 1e-3 * np.eye(s_train.shape[1])
    w = np.linalg.solve(cov, mu1 - mu0)
    thr = 0.5 * (mu0 + mu1) @ w
    acc = 0.5 * ((s_test @ w < thr).mean() + (r_test @ w >= thr).mean())
    return {"real_clips": len(real_parts), "synthetic_frames": int(len(s)), "real_frames": int(len(r)),
            "band_effect_size_synthetic_vs_real_median": round(effect(s, r), 3),
            "band_effect_size_real_vs_real_median": round(effect(r1, r2), 3),
            "frame_lda_balanced_accuracy_synthetic_vs_real": round(float(acc), 3)}


def run(out_dir: Path, quick: bool) -> dict:
    """Run every measurement; write ``out_dir/corpus_audio.json``; return the results."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict = {"quick": quick, "machine": describe()}
    with tempfile.TemporaryDirectory(prefix="psfa-bench-corpus-") as tmp:
        work = Path(tmp)
        result["synthesis"] = bench_synthesis(work, quick)
        speech = _minute_of_speech(quick)
        result["features"] = bench_features(quick, speech)
        corpus_root = Path(result["synthesis"].pop("corpus"))
        result["pairing"] = bench_pairing(corpus_root, quick)
        result["domain_gap"] = bench_domain_gap(corpus_root, quick)
    result["machine_after"] = load_after()
    write_results(out_dir / "corpus_audio.json", result)
    return result


if __name__ == "__main__":  # python -m psfa.bench.corpus_audio OUT [--quick]
    import sys

    logging.basicConfig(level=logging.INFO)
    args = [a for a in sys.argv[1:] if a != "--quick"]
    res = run(Path(args[0] if args else "bench-out"), quick="--quick" in sys.argv)
    sys.stdout.write(json.dumps(res, indent=1) + "\n")
