"""Quality metrics: AVD-L / AVD-F, lip closure on bilabial segments, style identification.

All distances are in mm. Arrays follow the project's layout: motion ``(T, N, 3)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from psfa.stats import pearson
from psfa.topology import Topology


def _common(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = min(len(pred), len(gt))
    if t == 0:
        raise ValueError("empty sequences")
    return np.asarray(pred[:t], np.float32), np.asarray(gt[:t], np.float32)


def vertex_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """``(T, N)`` per-vertex L2 distance (mm) over the common frames of ``pred`` and ``gt``."""
    p, g = _common(pred, gt)
    return np.linalg.norm(p - g, axis=-1)


def avd(pred: np.ndarray, gt: np.ndarray, vertices: np.ndarray) -> float:
    """Average vertex distance (mm) over ``vertices`` and all frames (the paper's AVD)."""
    return float(vertex_errors(pred, gt)[:, vertices].mean())


@dataclass
class RegionErrors:
    """AVD-L (lips) and AVD-F (face without eyes) in mm, and the number of frames they average."""

    avd_l: float
    avd_f: float
    frames: int

    def to_dict(self) -> dict:
        return asdict(self)


def region_errors(pred: np.ndarray, gt: np.ndarray, topology: Topology) -> RegionErrors:
    err = vertex_errors(pred, gt)
    return RegionErrors(float(err[:, topology.regions["lips"]].mean()),
                        float(err[:, topology.regions["face"]].mean()), int(err.shape[0]))


def pooled(errors: list[RegionErrors]) -> RegionErrors:
    """Frame-weighted mean of per-clip errors (= the average over all validation frames)."""
    frames = sum(e.frames for e in errors)
    if frames == 0:
        return RegionErrors(float("nan"), float("nan"), 0)
    return RegionErrors(sum(e.avd_l * e.frames for e in errors) / frames,
                        sum(e.avd_f * e.frames for e in errors) / frames, frames)


def lip_gap(displacements: np.ndarray, identity: np.ndarray, topology: Topology) -> np.ndarray:
    """Inner-lip gap ``(T,)`` mm of ``identity + displacements`` (about 0 when the lips touch)."""
    return topology.lip_gap(np.asarray(identity, np.float32)[None] + np.asarray(displacements, np.float32))


# Bilabial closure -------------------------------------------------------------------------------
@dataclass(frozen=True)
class ClosureThreshold:
    """The gap below which lips count as closed, and the two levels it is derived from.

    ``closed_mm``: median over bilabial segments of the ground truth's minimum gap (how far apart the
    tracked lips are when the speaker closes them); ``open_mm``: median ground-truth gap over all
    frames (the typical gap of running speech). The threshold is their midpoint: a closure is a gap
    nearer the closed level than the open one.
    """

    threshold_mm: float
    closed_mm: float
    open_mm: float
    segments: int

    def to_dict(self) -> dict:
        return asdict(self)


def closure_threshold(gt_gaps: list[np.ndarray], segments: list[list[tuple[int, int]]]) -> ClosureThreshold:
    """Derive the closure threshold from ground-truth gaps ``(T,)`` and their bilabial frame spans."""
    minima = [float(g[a:b].min()) for g, segs in zip(gt_gaps, segments) for a, b in segs if b > a]
    all_frames = np.concatenate([np.asarray(g, np.float32) for g in gt_gaps]) if gt_gaps else np.zeros(0)
    if not minima or all_frames.size == 0:
        return ClosureThreshold(float("nan"), float("nan"), float("nan"), 0)
    closed = float(np.median(minima))
    open_ = float(np.median(all_frames))
    return ClosureThreshold(closed + 0.5 * (open_ - closed), closed, open_, len(minima))


@dataclass
class ClosureResult:
    """Bilabial closure over all segments: gap error and closure recall."""

    segments: int
    gap_error_mm: float
    """Mean |min gap of prediction - min gap of ground truth| over the segments."""
    gt_closures: int
    """Segments where the ground truth closes (min gap < threshold)."""
    recall: float
    """Fraction of ground-truth closures where the prediction closes too."""
    pred_min_gap_mm: float
    gt_min_gap_mm: float
    false_closure_rate: float = float("nan")
    """Of the frames outside bilabial segments where the ground truth is open (gap >= threshold), the
    fraction the prediction closes: a mouth that never opens has recall 1 and a false-closure rate 1."""

    def to_dict(self) -> dict:
        return asdict(self)


def closure_metrics(pred_gaps: list[np.ndarray], gt_gaps: list[np.ndarray], segments: list[list[tuple[int, int]]],
                    threshold_mm: float) -> ClosureResult:
    """Compare the minimum gap of prediction and ground truth within every bilabial frame span."""
    mp, mg = [], []
    open_total, open_closed = 0, 0
    for p, g, segs in zip(pred_gaps, gt_gaps, segments):
        t = min(len(p), len(g))
        outside = np.ones(t, bool)
        for a, b in segs:
            outside[a:min(b, t)] = False
        is_open = outside & (np.asarray(g[:t]) >= threshold_mm)
        open_total += int(is_open.sum())
        open_closed += int((is_open & (np.asarray(p[:t]) < threshold_mm)).sum())
        for a, b in segs:
            b = min(b, t)
            if b <= a:
                continue
            mp.append(float(np.min(p[a:b])))
            mg.append(float(np.min(g[a:b])))
    if not mp:
        nan = float("nan")
        return ClosureResult(0, nan, 0, nan, nan, nan)
    mp_a, mg_a = np.array(mp), np.array(mg)
    closed = mg_a < threshold_mm
    recall = float((mp_a[closed] < threshold_mm).mean()) if closed.any() else float("nan")
    false_rate = open_closed / open_total if open_total else float("nan")
    return ClosureResult(len(mp), float(np.abs(mp_a - mg_a).mean()), int(closed.sum()), recall,
                         float(mp_a.mean()), float(mg_a.mean()), float(false_rate))


# Style identification ---------------------------------------------------------------------------
def nearest_style_accuracy(codes: np.ndarray, labels: list[str], references: dict[str, np.ndarray]) -> float:
    """Fraction of ``codes (K, S)`` whose nearest reference code (L2) belongs to their own label."""
    if len(codes) == 0 or not references:
        return float("nan")
    names = sorted(references)
    refs = np.stack([np.asarray(references[n], np.float32) for n in names])
    d = np.linalg.norm(np.asarray(codes, np.float32)[:, None] - refs[None], axis=-1)
    guess = [names[i] for i in d.argmin(axis=1)]
    return float(np.mean([g == y for g, y in zip(guess, labels)]))


# What a user sees --------------------------------------------------------------------------------
def lagged_correlation(gt: np.ndarray, pred: np.ndarray, max_lag: int = 5) -> tuple[float, int]:
    """Best Pearson correlation of ``pred`` shifted by -max_lag..max_lag frames against ``gt``, and the lag.

    A positive lag means the prediction runs ahead of (is earlier than) the tracked motion by that many
    frames, a negative one that it comes late.
    """
    best, best_lag = float("-inf"), 0
    for lag in range(-max_lag, max_lag + 1):
        a, b = (gt[lag:], pred[: len(pred) - lag]) if lag >= 0 else (gt[:lag], pred[-lag:])
        c = pearson(np.asarray(a), np.asarray(b))
        if np.isfinite(c) and c > best:
            best, best_lag = c, lag
    return (best if np.isfinite(best) else float("nan")), best_lag


@dataclass
class MotionScores:
    """A prediction against tracked motion, next to a face that does not move (all-zero displacements).

    ``ratio_l`` = AVD-L / static AVD-L (1 = no better than not moving); ``gap_corr`` correlates the
    inner-lip gaps; ``amp_ratio`` = std of the predicted gap / std of the tracked gap (1 = as lively
    as the person, well below 1 = mumbling).
    """

    avd_l: float
    avd_f: float
    static_l: float
    static_f: float
    ratio_l: float
    ratio_f: float
    gap_corr: float
    gap_corr_best: float
    best_lag: int
    amp_ratio: float
    frames: int

    def to_dict(self) -> dict:
        return asdict(self)


def motion_scores(pred: np.ndarray, gt: np.ndarray, identity: np.ndarray, topology: Topology,
                  keep: np.ndarray | None = None) -> MotionScores:
    """Score ``pred`` against ``gt`` (both ``(T, N, 3)`` mm) on the frames in ``keep`` (default all)."""
    p, g = _common(pred, gt)
    keep = np.ones(len(g), bool) if keep is None else np.asarray(keep[: len(g)], bool)
    lips, face = topology.regions["lips"], topology.regions["face"]
    err = np.linalg.norm(p[keep] - g[keep], axis=-1)
    still = np.linalg.norm(g[keep], axis=-1)
    gp, gg = lip_gap(p, identity, topology)[keep], lip_gap(g, identity, topology)[keep]
    best, lag = lagged_correlation(gg, gp)
    s_l, s_f = float(still[:, lips].mean()), float(still[:, face].mean())
    a_l, a_f = float(err[:, lips].mean()), float(err[:, face].mean())
    return MotionScores(a_l, a_f, s_l, s_f, a_l / max(s_l, 1e-9), a_f / max(s_f, 1e-9), pearson(gg, gp), best,
                        lag, float(gp.std() / max(float(gg.std()), 1e-9)), int(keep.sum()))


def temporal_gaussian(motion: np.ndarray, sigma_frames: float) -> np.ndarray:
    """``motion (T, ...)`` smoothed along time with a Gaussian of ``sigma_frames`` (edges held)."""
    if sigma_frames <= 0 or len(motion) < 2:
        return np.asarray(motion, np.float32)
    r = int(np.ceil(3 * sigma_frames))
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
    k /= k.sum()
    x = np.asarray(motion, np.float64)
    padded = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    out = sum(w * padded[i:i + len(x)] for i, w in enumerate(k))
    return np.asarray(out, np.float32)


def error_breakdown(pred: np.ndarray, gt: np.ndarray, topology: Topology, keep: np.ndarray | None = None,
                    sigmas: tuple[float, ...] = (1.0, 2.0)) -> dict:
    """Where a prediction's lip error (AVD-L, ``pred``/``gt`` ``(T, N, 3)`` mm) comes from, as ratios to
    the static neutral face (all-zero displacements), each changing one thing of the prediction:

    - ``as_is``: the prediction itself (``ratio_l`` of :func:`motion_scores`);
    - ``session_mean``: a static face at the session's own mean pose (the tracked mean displacement):
      what a face that does not move reaches once it knows the person's average pose in this session;
    - ``oracle_offset``: the prediction's motion around its own mean, moved onto the session's mean
      pose (the error left by the dynamics alone);
    - ``oracle_gain``: that, with the motion scaled by the least-squares gain (``gain``) on the lips
      (the error left by timing and shape once offset and amplitude are known);
    - ``smooth_<s>``: the prediction smoothed in time with a Gaussian of ``s`` frames.

    Oracles use the ground truth and are diagnostics, not achievable scores."""
    p, g = _common(pred, gt)
    keep = np.ones(len(g), bool) if keep is None else np.asarray(keep[: len(g)], bool)
    lips = topology.regions["lips"]
    gl = g[:, lips].astype(np.float64)
    pl = p[:, lips].astype(np.float64)

    def ratio(x: np.ndarray) -> float:
        return float(np.linalg.norm(x[keep] - gl[keep], axis=-1).mean())

    static = float(np.linalg.norm(gl[keep], axis=-1).mean())
    g_mean, p_mean = gl[keep].mean(0), pl[keep].mean(0)
    motion = pl - p_mean
    den = float(np.square(motion[keep]).sum())
    gain = float((motion[keep] * (gl[keep] - g_mean)).sum() / den) if den > 0 else 0.0
    out = {"as_is": ratio(pl), "session_mean": ratio(np.broadcast_to(g_mean, gl.shape)),
           "oracle_offset": ratio(motion + g_mean), "oracle_gain": ratio(gain * motion + g_mean)}
    for s in sigmas:
        out[f"smooth_{s:g}"] = ratio(temporal_gaussian(pl, s))
    scaled = {k: v / max(static, 1e-9) for k, v in out.items()}
    scaled["gain"] = gain
    return scaled
