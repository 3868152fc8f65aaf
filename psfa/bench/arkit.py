"""ARKit-52 output: solver speed, round trips through the reference ARKit face, and real tracked clips.

``python -m psfa.bench.arkit --out DIR [--quick]`` (or the speed-suite entry ``run(out_dir, quick)``)
writes ``arkit.json`` and ``arkit.md`` with:

* speed: frames/s of :meth:`~psfa.export.arkit.solver.ArkitSolver.solve` on a 60 s clip (median of
  several runs; the rig build and the solver set-up are timed apart);
* round trip on the reference face: random sparse ARKit weight sets -> the reference face's shapes
  (mapped onto our topology by :func:`~psfa.export.arkit.reference.correspondence`) -> our solver ->
  weights; mean absolute weight error, overall and per shape;
* real tracked clips (the shared test videos): correlation of ``jawOpen`` with the inner-lip gap, the
  mesh -> weights -> mesh residual in mm on the lips and the face, a round trip of the clip's solved
  weights through the reference face, and how often ``mouthClose`` / ``mouthPress`` rise in the
  /p b m/ segments of a forced alignment of the clip's (ASR) transcript; beside it, what the tracked
  mesh shows in those segments (:func:`closure_cues`), the rise with one frame of alignment slack, and
  its chance level at random places away from the segments (:func:`control_spans`).

The reference face and the clips are read from the shared test data at run time; nothing of them is
written besides these figures.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from psfa.audio.alignment import align_phones, bilabial_segments
from psfa.bench.config import bench_clips
from psfa.bench.machine import cpu_model
from psfa.bench.real import track_cached
from psfa.export.animation import Animation
from psfa.export.arkit import ArkitSolver, SolverConfig, build_basis, solve_animation
from psfa.export.arkit.face import features, lip_sets
from psfa.export.arkit.names import ARKIT_NAMES, INDEX
from psfa.export.arkit.reference import correspondence, load_reference_face
from psfa.export.synthetic import jaw_open, syllable_openings
from psfa.stats import pearson
from psfa.topology import get_topology

log = logging.getLogger(__name__)

#: Video stems of the shared data the real-clip figures use, and those looked at while choosing the
#: solver's priors (psfa/bench/data/clips.json; the others are held out).
DEFAULT_CLIPS = tuple(Path(c).stem for c in bench_clips("arkit")["clips"])
TUNING_CLIPS = tuple(Path(c).stem for c in bench_clips("arkit")["tuning"])


@dataclass(frozen=True)
class ArkitBenchConfig:
    """Attributes:
        frames: length of the speed clip (25 fps).
        repeats: timed solver runs (the median is reported).
        round_trip_frames: weight sets per round-trip seed; seeds: their random seeds.
        max_active: at most this many shapes are on in a sparse set (at least one; weights U(0.1, 1)).
        clips: shared-data video stems for the real-clip figures.
        bilabial: forced-align the clips' transcripts for the /p b m/ figure (pocketsphinx).
    """

    frames: int = 1500
    repeats: int = 7
    round_trip_frames: int = 500
    seeds: tuple[int, ...] = (0, 1, 2)
    max_active: int = 5
    clips: tuple[str, ...] = DEFAULT_CLIPS
    bilabial: bool = True

    @classmethod
    def quick(cls) -> ArkitBenchConfig:
        return cls(frames=500, repeats=3, round_trip_frames=200, seeds=(0,), clips=DEFAULT_CLIPS[:1], bilabial=False)


def sparse_weights(num_frames: int, seed: int, max_active: int = 5, dense: bool = False) -> np.ndarray:
    """``(T, 52)`` random ARKit weight sets: 1..``max_active`` shapes on at U(0.1, 1) per frame (``dense``:
    every shape but ``tongueOut`` at U(0, 0.5)). ``tongueOut`` stays 0 (no face mesh shows it)."""
    rng = np.random.default_rng(seed)
    usable = [k for k, n in enumerate(ARKIT_NAMES) if n != "tongueOut"]
    w = np.zeros((num_frames, len(ARKIT_NAMES)))
    if dense:
        w[:, usable] = rng.uniform(0.0, 0.5, (num_frames, len(usable)))
        return w
    for t in range(num_frames):
        k = rng.choice(usable, size=rng.integers(1, max_active + 1), replace=False)
        w[t, k] = rng.uniform(0.1, 1.0, len(k))
    return w


def weight_errors(pred: np.ndarray, truth: np.ndarray) -> dict:
    """Mean absolute weight error overall (``tongueOut`` excluded), on the shapes that are on and off,
    and per shape."""
    usable = [k for k, n in enumerate(ARKIT_NAMES) if n != "tongueOut"]
    err = np.abs(np.asarray(pred, np.float64) - truth)
    on = truth[:, usable] > 0
    e = err[:, usable]
    return {"mae": round(float(e.mean()), 4), "mae_on": round(float(e[on].mean()), 4) if on.any() else None,
            "mae_off": round(float(e[~on].mean()), 4) if (~on).any() else None,
            "per_shape": {ARKIT_NAMES[k]: round(float(err[:, k].mean()), 4) for k in usable}}


def solver_speed(solver, displacements: np.ndarray, repeats: int) -> dict:
    """Frames/s of ``solver.solve(displacements)`` over ``repeats`` runs (after one warm-up)."""
    solver.solve(displacements[:10])
    runs, iters = [], []
    for _ in range(repeats):
        r = solver.solve(displacements)
        runs.append(len(displacements) / r.seconds)
        iters.append(r.iterations)
    return {"frames": int(len(displacements)), "fps_median": round(statistics.median(runs), 1),
            "fps_runs": [round(x, 1) for x in runs], "iterations": iters}


def _reference(shared_data: Path):
    return load_reference_face(shared_data / "meshes" / "arkit52")


def round_trip(face, topology, cfg: ArkitBenchConfig) -> dict:
    """Sparse (and dense) random weights -> reference face -> our topology -> our solver -> weights."""
    t0 = time.perf_counter()
    cor = correspondence(face, topology)
    ref_shapes = cor.map_displacements(face.dense_shapes())  # (52, N, 3)
    corr_s = time.perf_counter() - t0
    basis = build_basis(topology)
    out: dict = {"correspondence": {"control_fit_mm": round(cor.fit_mm, 3), "scale": round(cor.scale, 4),
                                    "seconds": round(corr_s, 2)},
                 "reference_shapes": list(face.names)}
    # frames are independent random sets here: the temporal prior is off; "no priors" = plain bounded LS
    variants = {"default priors (temporal off)": SolverConfig(temporal=0.0),
                "no priors": SolverConfig(temporal=0.0, symmetry=0.0, sparsity=0.0, shape_costs=(), rigid=False)}
    for label, scfg in variants.items():
        solver = ArkitSolver(basis, topology.regions["face"], topology.regions["lips"], scfg)
        for kind in ("sparse", "dense"):
            maes, on, off, per = [], [], [], []
            res_face, res_lips = [], []
            for seed in cfg.seeds:
                w = sparse_weights(cfg.round_trip_frames, seed, cfg.max_active, dense=kind == "dense")
                d = np.einsum("tk,knc->tnc", w, ref_shapes)
                r = solver.solve(d)
                e = weight_errors(r.weights, w)
                maes.append(e["mae"])
                on.append(e["mae_on"])
                off.append(e["mae_off"] if e["mae_off"] is not None else 0.0)
                per.append(e["per_shape"])
                res_face.append(float(r.residual_face_mm.mean()))
                res_lips.append(float(r.residual_lips_mm.mean()))
            per_shape = {n: round(float(np.mean([p[n] for p in per])), 4) for n in per[0]}
            out.setdefault(label, {})[kind] = {
                "mae": round(float(np.mean(maes)), 4), "mae_per_seed": maes,
                "mae_on": round(float(np.mean(on)), 4), "mae_off": round(float(np.mean(off)), 4),
                "residual_face_mm": round(float(np.mean(res_face)), 3),
                "residual_lips_mm": round(float(np.mean(res_lips)), 3),
                "worst_shapes": dict(sorted(per_shape.items(), key=lambda kv: -kv[1])[:8]),
                "per_shape": per_shape}
    return out


def bilabial_rise(weights: np.ndarray, spans: list[tuple[int, int]], margin: int = 3,
                  threshold: float = 0.02, slack: int = 0) -> dict:
    """Share of /p b m/ segments ``[a, b)`` in which ``mouthClose + (mouthPressLeft + Right) / 2`` rises:
    its peak inside the segment exceeds its mean over the ``margin`` frames before it by ``threshold``.

    ``slack`` (frames, a diagnostic; 0 is the issue's figure) allows for the forced alignment's timing:
    the segment is widened to ``[a - slack, b + slack)`` and the frames before end at ``a - slack``.
    """
    w = np.asarray(weights, np.float64)
    closing = w[:, INDEX["mouthClose"]] + 0.5 * (w[:, INDEX["mouthPressLeft"]] + w[:, INDEX["mouthPressRight"]])
    return _rise(closing, spans, margin, threshold, slack)


def _rise(x: np.ndarray, spans: list[tuple[int, int]], margin: int, threshold: float, slack: int = 0) -> dict:
    """Share of segments in which ``x (T,)`` peaks more than ``threshold`` above its mean before them."""
    rises = []
    for a, b in spans:
        a0, b0 = a - slack, min(len(x), b + slack)
        before = x[max(0, a0 - margin):max(0, a0)]
        if before.size == 0 or b0 <= a0:
            continue
        rises.append(bool(x[a0:b0].max() - before.mean() > threshold))
    return {"segments": len(rises), "rise_rate": round(float(np.mean(rises)), 3) if rises else None}


def control_spans(num_frames: int, spans: list[tuple[int, int]], draws: int = 20, seed: int = 0,
                  margin: int = 3, guard: int = 4) -> list[tuple[int, int]]:
    """Segments at random places away from the /p b m/ ones, ``draws`` per segment with its length: the
    chance level of :func:`bilabial_rise` (a segment and its ``margin`` frames before stay ``guard``
    frames clear of every /p b m/ segment)."""
    busy = np.zeros(num_frames + 1, bool)
    for a, b in spans:
        busy[max(0, a - guard):min(num_frames, b + guard)] = True
    rng = np.random.default_rng(seed)
    out: list[tuple[int, int]] = []
    for a, b in spans:
        n = b - a
        ok = [s for s in range(margin, num_frames - n + 1) if not busy[s - margin:s + n].any()]
        if n > 0 and ok:
            out += [(int(s), int(s) + n) for s in rng.choice(ok, size=draws)]
    return out


def closure_cues(gap: np.ndarray, chin_y: np.ndarray, upper_lip: np.ndarray, spans: list[tuple[int, int]],
                 closed_gap: float, margin: int = 3, drop_mm: float = 0.5, open_mm: float = 1.0) -> dict:
    """What the tracked mesh itself shows in the /p b m/ segments ``[a, b)`` (the cues the weights could rise on).

    Each segment (with up to ``margin`` frames before it) is one of: *closes* (the inner-lip gap falls by more than
    ``drop_mm`` from its mean over the frames before to its minimum in the segment, as in
    :func:`clip_figures`), *closed before* (it does not, and the gap before was already within ``open_mm``
    of ``closed_gap``), *never closes* (the segment's smallest gap stays more than ``open_mm`` above
    ``closed_gap``) or *other*. Over the closing segments, at each one's frame of smallest gap, minus the
    identity: the gap (below 0: tighter than the identity's closure), the chin height (below 0: a jaw held
    open behind sealed lips, the cue for ``jawOpen`` + ``mouthClose``) and the upper lip's vermilion
    height (below 0: a pressed, thinner lip, the cue for ``mouthPress``); and ``chin_kept``, the share of
    the chin's drop over the frames before that the closure keeps (ratio of the means).

    Args:
        gap: ``(T,)`` inner-lip gap, mm.
        chin_y: ``(T,)`` chin height relative to the identity, mm (mean y displacement of the chin).
        upper_lip: ``(T,)`` upper-lip vermilion height relative to the identity, mm.
        closed_gap: the identity's inner-lip gap, mm.
    Returns:
        counts per kind, and the means (p25, p75) above over the closing segments (``None`` if none).
    """
    kinds = {"closes": 0, "closed_before": 0, "never_closes": 0, "other": 0}
    at_c: dict[str, list[float]] = {"gap_mm": [], "chin_mm": [], "upper_lip_mm": []}
    chin_before: list[float] = []
    for a, b in spans:
        if a < 1 or b <= a:  # as bilabial_rise: a segment needs a frame before it
            continue
        lo_b = max(0, a - margin)
        before = float(gap[lo_b:a].mean())
        low = float(gap[a:b].min())
        if before - low > drop_mm:
            kinds["closes"] += 1
            c = a + int(np.argmin(gap[a:b]))
            at_c["gap_mm"].append(float(gap[c]) - closed_gap)
            at_c["chin_mm"].append(float(chin_y[c]))
            at_c["upper_lip_mm"].append(float(upper_lip[c]))
            chin_before.append(float(chin_y[lo_b:a].mean()))
        elif before < closed_gap + open_mm:
            kinds["closed_before"] += 1
        elif low > closed_gap + open_mm:
            kinds["never_closes"] += 1
        else:
            kinds["other"] += 1
    out: dict[str, Any] = {"segments": int(sum(kinds.values())), **kinds}
    for key, vals in at_c.items():
        x = np.asarray(vals)
        out[key] = ({"mean": round(float(x.mean()), 3), "p25": round(float(np.percentile(x, 25)), 3),
                     "p75": round(float(np.percentile(x, 75)), 3)} if x.size else None)
    drop = float(np.mean(chin_before)) if chin_before else 0.0
    out["chin_before_mm"] = round(drop, 3) if chin_before else None
    out["chin_kept"] = round(float(np.mean(at_c["chin_mm"])) / drop, 3) if drop < -0.2 else None
    return out


def closure_signals(rec, topology) -> tuple[np.ndarray, np.ndarray]:
    """``(T,)`` chin height and ``(T,)`` upper-lip vermilion height of a recording, both relative to its
    identity in mm: the mean y displacement of the rig's chin vertices, and that of the central upper
    outer lip contour minus the central upper inner one (a third of the mouth's width either side)."""
    f = features(topology, np.asarray(rec.identity, np.float64))
    d = np.asarray(rec.displacements, np.float64)
    central = lambda idx: idx[np.abs(f.p[idx, 0]) < 0.4 * f.half_width]  # noqa: E731
    chin = d[:, lip_sets(f)["chin"], 1].mean(axis=1)
    upper = d[:, central(f.upper_outer), 1].mean(axis=1) - d[:, central(f.upper_inner), 1].mean(axis=1)
    return chin, upper


def clip_figures(rec, topology, face=None, bilabial: bool = True) -> dict:
    """Figures of one tracked recording (see the module docstring)."""
    anim = Animation(rec.displacements, rec.identity, topology.triangles, fps=rec.fps, topology=topology.name)
    track = solve_animation(anim)
    w = track.weights
    gap = topology.lip_gap(anim.vertices())
    data_face = np.linalg.norm(rec.displacements[:, topology.regions["face"]], axis=-1).mean()
    data_lips = np.linalg.norm(rec.displacements[:, topology.regions["lips"]], axis=-1).mean()
    out: dict[str, Any] = {"frames": int(anim.num_frames),
           "jawopen_lip_gap_correlation": round(pearson(w[:, INDEX["jawOpen"]], gap), 4),
           "residual_face_mm": round(float(track.fit.residual_face_mm.mean()), 3),
           "residual_lips_mm": round(float(track.fit.residual_lips_mm.mean()), 3),
           "motion_face_mm": round(float(data_face), 3), "motion_lips_mm": round(float(data_lips), 3),
           "solve_ms": round(track.fit.seconds * 1e3, 1), "iterations": track.fit.iterations,
           "mean_weights_top": {ARKIT_NAMES[k]: round(float(w[:, k].mean()), 3) for k in np.argsort(-w.mean(0))[:8]}}
    if face is not None:  # the clip's weights -> reference face -> our topology -> weights again
        cor = correspondence(face, topology, rec.identity)
        ref = cor.map_displacements(face.dense_shapes())
        again = ArkitSolver(build_basis(topology, rec.identity), topology.regions["face"],
                            topology.regions["lips"]).solve(np.einsum("tk,knc->tnc", w, ref))
        e = weight_errors(again.weights, w)
        out["round_trip_via_reference"] = {"mae": e["mae"], "worst_shapes": dict(
            sorted(e["per_shape"].items(), key=lambda kv: -kv[1])[:5]),
            "jawopen_mae": e["per_shape"]["jawOpen"]}
    if bilabial and rec.transcript:
        phones = align_phones(rec.audio, rec.transcript, rec.sample_rate)
        spans = [p.frames(rec.fps, anim.num_frames) for p in bilabial_segments(phones)]
        out["bilabial"] = bilabial_rise(w, spans)
        # the same test on the lip gap itself: does the tracked mesh close in those segments? And the
        # weights' rise rate in only the segments where it does
        closes = [(a, b) for a, b in spans if a >= 1 and gap[max(0, a - 3):a].mean() - gap[a:b].min() > 0.5]
        out["bilabial"]["lip_gap_closes_rate"] = round(len(closes) / len(spans), 3) if spans else None
        out["bilabial"]["rise_rate_where_lips_close"] = bilabial_rise(w, closes)["rise_rate"]
        # diagnostics beside the figure: one frame of alignment slack, and the chance level
        # (the same tests at random places away from the /p b m/ segments)
        out["bilabial"]["slack_1_frame"] = {"rise_rate": bilabial_rise(w, spans, slack=1)["rise_rate"],
                                            "lip_gap_closes_rate": _rise(-gap, spans, 3, 0.5, slack=1)["rise_rate"]}
        ctrl = control_spans(anim.num_frames, spans)
        out["bilabial"]["random_places"] = {"segments": len(ctrl), "rise_rate": bilabial_rise(w, ctrl)["rise_rate"],
                                            "lip_gap_closes_rate": _rise(-gap, ctrl, 3, 0.5)["rise_rate"]}
        chin, upper = closure_signals(rec, topology)
        out["bilabial"]["tracked_mesh"] = closure_cues(gap, chin, upper, spans,
                                                      float(topology.lip_gap(rec.identity[None].astype(np.float64))[0]))
    return out


def run(out_dir: Path | str, quick: bool = False, config: ArkitBenchConfig | None = None,
        shared_data: Path | None = None, cache: Path | None = None) -> dict:
    """All figures; writes ``arkit.json`` and ``arkit.md`` under ``out_dir``. Parts that need the shared
    data are skipped (with a note) when it is absent."""
    cfg = config or (ArkitBenchConfig.quick() if quick else ArkitBenchConfig())
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    topology = get_topology()
    results: dict = {"machine": {"cpu": cpu_model(), "cores": os.cpu_count(),
                                 "load_average_1m": round(os.getloadavg()[0], 2)},
                     "config": asdict(cfg), "notes": []}
    t0 = time.perf_counter()
    basis = build_basis(topology)
    rig_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver = ArkitSolver(basis, topology.regions["face"], topology.regions["lips"])
    setup_s = time.perf_counter() - t0
    results["rig"] = {"build_ms": round(rig_s * 1e3, 1), "solver_setup_ms": round(setup_s * 1e3, 1),
                      "conditioning": round(solver.conditioning, 1), "version": basis.version}
    shared = Path(shared_data) if shared_data else _default_shared()
    face = None
    if shared is not None and (shared / "meshes" / "arkit52").is_dir():
        face = _reference(shared)
    # speed: a 60 s clip of reference-face speech-like weights if the face is here, else synthetic jaw motion
    if face is not None:
        ref = correspondence(face, topology).map_displacements(face.dense_shapes())
        w = _speech_like(cfg.frames)
        speed_clip = np.einsum("tk,knc->tnc", w, ref).astype(np.float32)
    else:
        speed_clip = jaw_open(topology, syllable_openings(cfg.frames, max_mm=12.0))
    results["speed"] = solver_speed(solver, speed_clip, cfg.repeats)
    if face is None:
        results["notes"].append("shared data absent: no round trip and no real clips")
        _write(out_dir, results)
        return results
    assert shared is not None  # the face was read from it
    results["round_trip"] = round_trip(face, topology, cfg)
    clips = {}
    for stem in cfg.clips:
        video = shared / "videos" / f"{stem}.mp4"
        if not video.is_file():
            continue
        rec = track_cached(video, Path(cache) if cache else out_dir / "recordings")
        clips[stem] = clip_figures(rec, topology, face, cfg.bilabial)
        clips[stem]["tuning_clip"] = stem in TUNING_CLIPS
        log.info("%s: %s", stem, clips[stem])
    results["clips"] = clips
    _write(out_dir, results)
    return results


def _speech_like(num_frames: int, seed: int = 0) -> np.ndarray:
    """Smooth bursts of every shape (about 12 on at a time), 25 fps."""
    from scipy.ndimage import gaussian_filter1d

    rng = np.random.default_rng(seed)
    w = np.zeros((num_frames, len(ARKIT_NAMES)))
    for k, name in enumerate(ARKIT_NAMES):
        if name == "tongueOut":
            continue
        bursts = (rng.random(num_frames) < 0.02) * rng.uniform(0.3, 1.0, num_frames)
        w[:, k] = np.clip(gaussian_filter1d(bursts, 3.0) * 8.0, 0.0, 1.0)
    return w


def _default_shared() -> Path | None:
    here = Path(__file__).resolve().parents[2]
    path = Path(os.environ.get("PSFA_SHARED_DATA", here.parent / "shared" / "data"))
    return path if (path / "MANIFEST.tsv").is_file() else None


def _write(out_dir: Path, results: dict) -> None:
    (out_dir / "arkit.json").write_text(json.dumps(results, indent=2))
    (out_dir / "arkit.md").write_text(markdown(results))


def markdown(results: dict) -> str:
    """A short report of :func:`run`'s figures."""
    m = results["machine"]
    lines = ["# ARKit-52 output: measured figures", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, load average {m['load_average_1m']} at the start.", ""]
    s = results["speed"]
    lines += [f"Solver: {s['frames']} frames, median {s['fps_median']:.0f} frames/s over {len(s['fps_runs'])} runs "
              f"({', '.join(f'{x:.0f}' for x in s['fps_runs'])}); iterations {s['iterations']}. Rig build "
              f"{results['rig']['build_ms']:.0f} ms, solver set-up {results['rig']['solver_setup_ms']:.0f} ms.", ""]
    rt = results.get("round_trip")
    if rt:
        lines += ["| round trip (reference face) | sets | MAE | MAE on | MAE off | residual face / lips mm |",
                  "|---|---|---|---|---|---|"]
        for label in ("default priors (temporal off)", "no priors"):
            for kind in ("sparse", "dense"):
                r = rt[label][kind]
                lines.append(f"| {label} | {kind} | {r['mae']:.4f} | {r['mae_on']:.3f} | {r['mae_off']:.4f} | "
                             f"{r['residual_face_mm']:.2f} / {r['residual_lips_mm']:.2f} |")
        lines.append("")
    clips = results.get("clips") or {}
    if clips:
        lines += ["| clip | frames | corr(jawOpen, lip gap) | residual face / lips mm | motion face / lips mm | "
                  "round trip MAE | /p b m/ rise |", "|---|---|---|---|---|---|---|"]
        for stem, c in clips.items():
            b = c.get("bilabial") or {}
            rise = f"{b['rise_rate']:.2f} of {b['segments']}" if b.get("rise_rate") is not None else "-"
            if b.get("rise_rate_where_lips_close") is not None:
                rise += f" ({b['rise_rate_where_lips_close']:.2f} where the lips close: {b['lip_gap_closes_rate']:.2f})"
            rtm = c.get("round_trip_via_reference", {}).get("mae")
            lines.append(f"| {stem}{' (tuning)' if c.get('tuning_clip') else ''} | {c['frames']} | "
                         f"{c['jawopen_lip_gap_correlation']:.3f} | {c['residual_face_mm']:.2f} / "
                         f"{c['residual_lips_mm']:.2f} | {c['motion_face_mm']:.2f} / {c['motion_lips_mm']:.2f} | "
                         f"{rtm if rtm is not None else '-'} | {rise} |")
    cues = {stem: c["bilabial"]["tracked_mesh"] for stem, c in clips.items()
            if (c.get("bilabial") or {}).get("tracked_mesh")}
    if cues:
        mm = lambda x: "-" if x is None else f"{x['mean']:.2f} [{x['p25']:.2f}, {x['p75']:.2f}]"  # noqa: E731
        rate = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
        lines += ["", "| /p b m/ in the tracked mesh | segments | close | closed before | never close | gap at closure "
                  "- identity mm | chin mm | chin drop kept | upper lip height mm | rise / lips close, 1 frame slack | "
                  "rise / lips close, random places |", "|---|---|---|---|---|---|---|---|---|---|---|"]
        for stem, t in cues.items():
            b = clips[stem]["bilabial"]
            sl, rp = b.get("slack_1_frame") or {}, b.get("random_places") or {}
            lines.append(f"| {stem} | {t['segments']} | {t['closes']} | {t['closed_before']} | {t['never_closes']} | "
                         f"{mm(t['gap_mm'])} | {mm(t['chin_mm'])} | {rate(t['chin_kept'])} | {mm(t['upper_lip_mm'])} | "
                         f"{rate(sl.get('rise_rate'))} / {rate(sl.get('lip_gap_closes_rate'))} | "
                         f"{rate(rp.get('rise_rate'))} / {rate(rp.get('lip_gap_closes_rate'))} |")
    for note in results.get("notes", []):
        lines.append(f"- {note}")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m psfa.bench.arkit", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, required=True, help="folder for arkit.json and arkit.md")
    p.add_argument("--quick", action="store_true", help="a short run (one clip, fewer frames)")
    p.add_argument("--cache", type=Path, default=None, help="folder caching tracked recordings")
    p.add_argument("--clips", default=None, help="comma-separated video stems of the shared data")
    p.add_argument("--repeats", type=int, default=None, help="timed solver runs")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    cfg = ArkitBenchConfig.quick() if args.quick else ArkitBenchConfig()
    if args.clips:
        cfg = replace(cfg, clips=tuple(c.strip() for c in args.clips.split(",") if c.strip()))
    if args.repeats:
        cfg = replace(cfg, repeats=args.repeats)
    run(args.out, args.quick, cfg, cache=args.cache)
    log.info("wrote %s", args.out / "arkit.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
