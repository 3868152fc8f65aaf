"""Retargeting proof: an animation's solved ARKit weights drive a real ARKit-rigged face, rendered beside
the animation's own mesh.

``render_arkit_mp4(animation, face, out)`` writes a ``2 * size`` wide MP4 (psfa mesh | ARKit face
driven by the weights) with the animation's audio, and returns figures measured on the way: the
solver's residual, and how well the ARKit face's inner-lip gap follows the psfa mesh's (correlation,
and the linear gain between the two in mm per mm). The ARKit face is read at run time from a folder
or zip the user names (:func:`psfa.export.arkit.reference.load_reference_face`); psfa ships none.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from psfa.errors import UserError
from psfa.export.animation import Animation
from psfa.export.arkit import solve_animation
from psfa.export.arkit.reference import reference_lip_gap
from psfa.render.encoder import Mp4Writer
from psfa.render.overlay import Blender, text_overlay
from psfa.render.video import VideoConfig, open_renderer
from psfa.stats import pearson
from psfa.topology import get_topology

log = logging.getLogger(__name__)


def render_arkit_mp4(animation: Animation, face, out_path: Path | str, size: int = 512, config=None,
                     progress: Callable[[str, float], None] | None = None, solver_config=None) -> dict:
    """Render ``animation`` | the ARKit ``face`` driven by its solved weights; returns the figures.

    Args:
        face: a :class:`~psfa.export.arkit.reference.ReferenceFace`.
        config: a :class:`~psfa.render.video.VideoConfig` (look, encoder, backend).
        solver_config: an :class:`~psfa.export.arkit.ArkitConfig` for the solve.
    """
    cfg = config or VideoConfig()
    try:
        rcfg = replace(cfg.render, size=int(size))
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    out_path = Path(out_path)
    track = solve_animation(animation, solver_config)
    ours = animation.vertices()
    theirs = face.vertices(track.weights)
    t = animation.num_frames
    gap_ours = _topology_gap(animation, ours)
    gap_theirs = reference_lip_gap(face, theirs)
    # One renderer for both faces (EGL contexts of one display cannot be closed independently): the two
    # meshes side by side in one square scene twice the panel size, cropped to the band they fill.
    shift_ours, shift_theirs = _side_by_side(animation.identity, face.neutral)
    both_tri = np.concatenate([animation.triangles, face.triangles + animation.num_vertices])
    both_identity = np.concatenate([animation.identity + shift_ours, face.neutral + shift_theirs])
    square = replace(rcfg, size=2 * rcfg.size)
    width, height, top = _crop(both_identity, square)
    start = time.perf_counter()
    with open_renderer(both_identity, both_tri, square, cfg.backend) as renderer, \
            Mp4Writer(out_path, width, height, animation.fps, animation.audio, animation.sample_rate,
                      num_frames=t, config=cfg.encoder) as writer:
        blend = None
        if cfg.labels:
            blend = Blender(text_overlay(width, height, [(0.01, f"psfa mesh ({animation.topology})"),
                                                         (0.51, "ARKit face, solved weights")],
                                         max(8, rcfg.size // 40)))
        step = max(1, t // 100)
        for k in range(t):
            image = renderer.shaded(np.concatenate([ours[k] + shift_ours, theirs[k] + shift_theirs]))
            frame = np.ascontiguousarray(image[top:top + height])
            writer.write(blend(frame) if blend is not None else frame)
            if progress is not None and (k % step == 0 or k == t - 1):
                progress("render", (k + 1) / t)
    seconds = time.perf_counter() - start
    gain = float(np.polyfit(gap_ours, gap_theirs, 1)[0]) if np.std(gap_ours) > 1e-6 else float("nan")
    figures = {"frames": t, "render_fps": round(t / max(seconds, 1e-9), 1), **track.fit.summary(),
               "lip_gap_correlation": round(pearson(gap_ours, gap_theirs), 4),
               "lip_gap_gain": round(gain, 3),
               "lip_gap_mm": {"psfa_mean": round(float(gap_ours.mean()), 3),
                              "arkit_mean": round(float(gap_theirs.mean()), 3)}}
    log.info("ARKit retargeting video %s: %s", out_path, figures)
    return figures


def _topology_gap(animation: Animation, vertices: np.ndarray) -> np.ndarray:
    return get_topology(animation.topology).lip_gap(vertices)


def _side_by_side(left: np.ndarray, right: np.ndarray, gap_mm: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Offsets ``(3,)`` that put ``left`` and ``right`` next to each other, centred on x = 0, their
    bounding-box centres at y = 0 and their fronts at z = 0."""
    def box(p):
        return p.min(axis=0), p.max(axis=0)

    (lo_a, hi_a), (lo_b, hi_b) = box(left), box(right)
    half = 0.5 * (hi_a[0] - lo_a[0] + hi_b[0] - lo_b[0] + gap_mm)
    shift_a = np.array([-half - lo_a[0], -0.5 * (lo_a[1] + hi_a[1]), -hi_a[2]])
    shift_b = np.array([half - hi_b[0], -0.5 * (lo_b[1] + hi_b[1]), -hi_b[2]])
    return shift_a.astype(np.float32), shift_b.astype(np.float32)


def _crop(vertices: np.ndarray, config) -> tuple[int, int, int]:
    """Width, height and top row of the band of the square render that holds both faces (even sizes)."""
    size = config.size
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    extent = float(max(hi[0] - lo[0], hi[1] - lo[1])) * config.margin
    rows = int(np.ceil((hi[1] - lo[1]) * 1.12 / extent * size))
    rows = min(size, rows + rows % 2)
    return size, rows, (size - rows) // 2
