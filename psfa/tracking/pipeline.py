"""``track``: a talking video -> :class:`Recording`.

Steps: probe and check limits -> decode 16 kHz audio on the video clock -> face mesh per frame
(video mode, refined landmarks) -> pixel points -> metric scale (median interpupillary distance =
63 mm) -> robust similarity Procrustes of every frame onto the identity on the topology's ``stable``
vertices (twice: first onto the template, then onto the estimated identity) -> identity = per-vertex
median of the closed-mouth frames (lowest 20% inner-lip gap) -> displacements -> resampling onto the
25 fps grid by time (variable frame rate is fine; short gaps interpolated) -> Savitzky-Golay smoothing
-> quality report -> optional ASR.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from psfa.errors import InputMediaError
from psfa.progress import Progress
from psfa.topology import get_topology
from psfa.topology.mediapipe import MEAN_IPD_MM, NUM_VERTICES, landmarks_to_points
from psfa.tracking import geometry as geo
from psfa.tracking.asr import transcribe
from psfa.tracking.config import TrackConfig
from psfa.tracking.landmarks import FaceMeshTracker
from psfa.tracking.media import decode_audio, iter_frames, probe
from psfa.tracking.quality import build_report, lip_speech_sync
from psfa.tracking.recording import Recording
from psfa.tracking.smoothing import closure_lift_mm, get_smoothing, jitter_mm, smooth_motion, smooth_series

log = logging.getLogger(__name__)

#: Fraction of tracked frames (lowest inner-lip gap) whose median is the identity mesh.
CLOSED_MOUTH_QUANTILE = 0.2


def _noop(stage: str, fraction: float) -> None:
    return None


def check_duration(duration_s: float, config: TrackConfig, name: str) -> None:
    if duration_s < config.min_seconds:
        raise InputMediaError(f"{name} lasts {duration_s:.1f} s; at least {config.min_seconds:g} s of talking video is needed",
                              code="too-short")
    if duration_s > config.max_seconds:
        raise InputMediaError(f"{name} lasts {duration_s:.1f} s; at most {config.max_seconds:g} s is accepted",
                              code="too-long")


def _landmark_pass(path: Path, config: TrackConfig, fps_hint: float, duration_s: float, progress: Progress,
                   span: tuple[float, float]):
    """Run the face mesh over every frame. Returns times (F,), landmarks (F, 478, 3) NaN when lost,
    face counts (F,) -1 when unchecked, processed frame size."""
    check_every = int(round(config.face_check_interval_s * (fps_hint or 25.0))) if config.face_check_interval_s > 0 else 0
    times, marks, counts = [], [], []
    size = (0, 0)
    empty = np.full((478, 3), np.nan, np.float32)
    with FaceMeshTracker(config.min_detection_confidence, config.min_tracking_confidence, check_every,
                         config.warmup_passes) as fm:
        for frame in iter_frames(path, config.max_long_side, config.end_s):
            size = (frame.image.shape[1], frame.image.shape[0])
            out = fm.process(frame.image)
            times.append(frame.t)
            marks.append(out.landmarks if out.landmarks is not None else empty)
            counts.append(-1 if out.num_faces is None else out.num_faces)
            if frame.index % 25 == 0:
                done = min(1.0, frame.t / max(duration_s, 1e-6))
                progress("landmarks", span[0] + (span[1] - span[0]) * done)
    if not times:
        raise InputMediaError(f"{path.name}: no picture can be decoded", code="not-a-video")
    return np.asarray(times), np.stack(marks), np.asarray(counts), size


def _fit(points_mm: np.ndarray, topo, iterations: int = 2):
    """Align ``(F, 478, 3)`` camera-space mm points; returns aligned points, identity, similarity, rms."""
    stable = topo.regions["stable"]
    reference = topo.template.astype(np.float64)
    for it in range(iterations + 1):
        s, r, t, rms = geo.robust_align(points_mm, reference, stable)
        aligned = geo.apply_similarity(points_mm, s, r, t)
        gap = topo.lip_gap(aligned[:, :NUM_VERTICES])
        closed = gap <= np.quantile(gap, CLOSED_MOUTH_QUANTILE)
        identity = np.median(aligned[closed, :NUM_VERTICES], axis=0)
        if it < iterations:
            ipd = float(np.median(geo.interpupillary_px(aligned)))
            centre = identity[topo.regions["stable"]].mean(axis=0)
            reference = centre + (identity - centre) * (MEAN_IPD_MM / ipd)
    return aligned, identity, (s, r, t), rms


def _resample(times: np.ndarray, values: np.ndarray, grid: np.ndarray, max_gap_s: float, step_s: float):
    """Linear interpolation of ``(F, ...)`` values at tracked ``times`` onto ``grid``.

    Returns the resampled values and a ``(len(grid),)`` reliability: 1 between neighbouring frames,
    0.5 across short gaps, 0 across gaps longer than ``max_gap_s`` and beyond the ends (held values).
    """
    hi = np.clip(np.searchsorted(times, grid), 1, len(times) - 1) if len(times) > 1 else np.zeros(len(grid), int)
    lo = np.maximum(hi - 1, 0)
    span = times[hi] - times[lo]
    w = np.where(span > 0, (grid - times[lo]) / np.where(span > 0, span, 1.0), 0.0).clip(0.0, 1.0)
    shape = (-1,) + (1,) * (values.ndim - 1)
    out = values[lo] * (1 - w).reshape(shape) + values[hi] * w.reshape(shape)
    rel = np.where(span <= 1.5 * step_s, 1.0, 0.5)
    rel[span > max_gap_s] = 0.0
    outside = (grid < times[0] - step_s) | (grid > times[-1] + step_s)
    rel[outside] = 0.0
    return out, rel


def track(video_path: Path | str, out_dir: Path | str | None = None, progress: Progress | None = None,
          config: TrackConfig | None = None) -> Recording:
    """Track a talking video into a :class:`Recording` (saved to ``out_dir`` when given).

    ``progress(stage, fraction)`` receives the stage name (probe, audio, landmarks, align, smooth,
    transcribe, done) and the overall fraction done, which never decreases.

    Raises:
        InputMediaError: codes ``not-a-video``, ``no-audio``, ``too-short``, ``too-long``, ``no-face``,
            ``multiple-faces``, ``face-too-small``.
    """
    cfg = config or TrackConfig()
    progress = progress or _noop
    path = Path(video_path)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    progress("probe", 0.0)
    info = probe(path)
    if not info.has_audio:
        raise InputMediaError(f"{path.name} has no audio track; enrollment needs the voice", code="no-audio")
    header_s = min(info.duration_s, cfg.end_s) if cfg.end_s is not None else info.duration_s
    check_duration(header_s, cfg, path.name)
    topo = get_topology(cfg.topology)
    if topo.num_vertices != NUM_VERTICES:
        raise ValueError(f"only the {NUM_VERTICES}-vertex MediaPipe topology can be tracked, not {cfg.topology!r}")

    timings["setup"] = time.perf_counter() - t0
    progress("audio", 0.01)
    ta = time.perf_counter()
    audio = decode_audio(path, cfg.sample_rate, info.video_start_s, info.audio_start_s, cfg.av_offset_s)
    timings["audio"] = time.perf_counter() - ta

    t1 = time.perf_counter()
    times, marks, counts, (w, h) = _landmark_pass(path, cfg, info.fps, header_s, progress,
                                                   (0.03, 0.75 if cfg.asr else 0.9))
    timings["landmarks"] = time.perf_counter() - t1
    step = float(np.median(np.diff(times))) if len(times) > 1 else 1.0 / (info.fps or 25.0)
    duration = float(times[-1] + step)
    check_duration(duration, cfg, path.name)  # the header may lie; the decoded frames do not

    tracked = np.isfinite(marks[:, 0, 0])
    frac = float(tracked.mean())
    if frac < cfg.min_tracked_fraction:
        raise InputMediaError(f"{path.name}: a face was found in only {100 * frac:.0f}% of the frames "
                              f"(need {100 * cfg.min_tracked_fraction:.0f}%)", code="no-face")
    checked = counts >= 0
    second = float((counts[checked] >= 2).mean()) if checked.any() else 0.0
    if second > cfg.max_second_face_fraction:
        raise InputMediaError(f"{path.name}: more than one face in {100 * second:.0f}% of the checked frames; "
                              "the video must show one person", code="multiple-faces")
    ts = times[tracked]
    pts = landmarks_to_points(marks[tracked].astype(np.float64), w, h)
    scale_to_src = max(info.width, info.height) / max(w, h) if w else 1.0  # frames may be rotated
    ipd_px = geo.interpupillary_px(pts) * scale_to_src
    face_w = np.ptp(pts[:, :NUM_VERTICES, 0], axis=1) * scale_to_src
    if float(np.median(ipd_px)) < cfg.min_face_px:
        raise InputMediaError(f"{path.name}: the face is too small ({np.median(ipd_px):.0f} px between the eyes, "
                              f"need {cfg.min_face_px:g})", code="face-too-small")

    progress("align", 0.75 if cfg.asr else 0.9)
    t2 = time.perf_counter()
    k = geo.mm_per_pixel(pts)
    aligned, identity, (s, r, tr), rms = _fit(pts * k, topo)
    disp_src = aligned[:, :NUM_VERTICES] - identity
    poses_src = geo.pose_matrices(s, r, tr)
    conf_src = np.exp(-0.5 * (rms / (3.0 * float(np.median(rms)) + 1e-9)) ** 2)

    num = max(1, int(np.floor(duration * cfg.fps + 1e-6)))
    grid = np.arange(num) / cfg.fps
    disp, rel = _resample(ts, disp_src, grid, cfg.max_interp_gap_s, step)
    poses, _ = _resample(ts, poses_src, grid, cfg.max_interp_gap_s, step)
    conf, _ = _resample(ts, conf_src, grid, cfg.max_interp_gap_s, step)
    confidence = (conf * rel).astype(np.float32)

    progress("smooth", 0.77 if cfg.asr else 0.95)
    sm = get_smoothing(cfg.smoothing)
    smoothed = smooth_motion(disp, topo.regions["lips"], sm)
    poses = geo.orthonormalise_poses(smooth_series(poses.reshape(num, 16), sm.face_window).reshape(num, 4, 4))
    timings["align_smooth"] = time.perf_counter() - t2

    raw_gap = topo.lip_gap(identity[None] + disp)
    gap = topo.lip_gap(identity[None] + smoothed)
    ok = confidence > 0
    quality = build_report(
        duration_s=duration, frames=num, times=times, tracked=tracked, width=info.width, height=info.height,
        ipd_px=ipd_px, face_width_px=face_w, second_face_fraction=second,
        jitter_raw_mm=jitter_mm(disp[ok], topo.regions["stable"]),
        jitter_mm=jitter_mm(smoothed[ok], topo.regions["stable"]),
        lip_gap_mm=gap[ok], closure=closure_lift_mm(raw_gap[ok], gap[ok]), align_rms_mm=rms,
        mm_per_px=k, audio_offset_s=cfg.av_offset_s + (info.audio_start_s or 0.0) - info.video_start_s,
        smoothing=cfg.smoothing, timings_s=timings)

    n_audio = int(round(num / cfg.fps * cfg.sample_rate))
    audio = audio[:n_audio] if audio.size >= n_audio else np.pad(audio, (0, n_audio - audio.size))
    quality["lip_speech_sync"] = lip_speech_sync(gap, audio, cfg.fps, cfg.sample_rate)

    transcript, words = "", []
    if cfg.asr:
        progress("transcribe", 0.8)
        t3 = time.perf_counter()
        result = transcribe(audio, cfg.sample_rate)
        transcript, words = result.text, result.words
        timings["asr"] = time.perf_counter() - t3
    timings["total"] = time.perf_counter() - t0
    quality["timings_s"] = {k2: round(v, 3) for k2, v in timings.items()}
    quality["speed_fps"] = round(len(times) / max(timings["landmarks"] + timings["align_smooth"], 1e-9), 1)

    rec = Recording(audio=audio, displacements=smoothed, identity=identity.astype(np.float32),
                    head_pose=poses.astype(np.float32), confidence=confidence, transcript=transcript,
                    quality=quality, topology=topo.name, source=path.name, words=words,
                    fps=cfg.fps, sample_rate=cfg.sample_rate)
    if out_dir is not None:
        rec.save(Path(out_dir))
    progress("done", 1.0)
    log.info("tracked %s: %d frames, %.0f%% tracked, jitter %.3f mm, %.1f s", path.name, num,
             100 * frac, quality["jitter_stable_mm"]["smoothed"], timings["total"])
    return rec
