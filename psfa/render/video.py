"""``render_mp4``: an :class:`~psfa.export.animation.Animation` -> an MP4 with its audio.

Modes:
    ``shaded``        lit skin, ``size x size``.
    ``wireframe``     lit skin with the mesh edges.
    ``side_by_side``  prediction | ground truth | per-vertex error heatmap (mm) with a colour bar;
                      ``3 * size + bar`` wide.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from psfa.errors import UserError
from psfa.export.animation import Animation
from psfa.progress import Progress
from psfa.render.encoder import EncoderConfig, Mp4Writer
from psfa.render.gl import RenderUnavailable
from psfa.render.overlay import Blender, colorbar_strip, colormap_lut, map_errors, nice_ceiling, text_overlay
from psfa.render.scene import FaceRenderer, RenderConfig
from psfa.render.software import SoftwareFaceRenderer

log = logging.getLogger(__name__)

MODES = ("shaded", "wireframe", "side_by_side")


@dataclass(frozen=True)
class VideoConfig:
    """Everything about a rendered video beyond the animation itself.

    Attributes:
        render: look of a panel (its ``size`` is overridden by ``render_mp4(size=...)``).
        encoder: x264 / AAC settings.
        error_max_mm: top of the heatmap scale; ``None``: the 99th percentile of the sequence's
            errors rounded up to a nice number.
        colormap: matplotlib colour map of the heatmap.
        labels: draw panel titles in ``side_by_side``.
        backend: ``auto`` (EGL, else the numpy rasteriser with a warning), ``egl`` or ``software``.
    """

    render: RenderConfig = field(default_factory=RenderConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    error_max_mm: float | None = None
    colormap: str = "inferno"
    labels: bool = True
    backend: str = "auto"


def _ground_truth_vertices(animation: Animation, ground_truth: Animation | np.ndarray) -> np.ndarray:
    if isinstance(ground_truth, Animation):
        gt = ground_truth.vertices()
    else:
        d = np.asarray(ground_truth, dtype=np.float32)
        if d.ndim != 3 or d.shape[1:] != animation.displacements.shape[1:]:
            raise UserError(f"ground truth displacements must be (T, {animation.num_vertices}, 3), got {d.shape}")
        gt = d + animation.identity
    if gt.shape[1] != animation.num_vertices:
        raise UserError(f"ground truth has {gt.shape[1]} vertices, the animation {animation.num_vertices}")
    if abs(gt.shape[0] - animation.num_frames) > 1:
        log.warning("ground truth has %d frames, prediction %d: rendering the common %d",
                    gt.shape[0], animation.num_frames, min(gt.shape[0], animation.num_frames))
    return gt


def open_renderer(identity: np.ndarray, triangles: np.ndarray, config: RenderConfig, backend: str = "auto"):
    """A :class:`FaceRenderer` (EGL) or, for ``software`` or when EGL is unavailable in ``auto``, a
    :class:`~psfa.render.software.SoftwareFaceRenderer`."""
    if backend not in ("auto", "egl", "software"):
        raise UserError(f"unknown render backend {backend!r}; choose auto, egl or software")
    if backend == "software":
        return SoftwareFaceRenderer(identity, triangles, config)
    try:
        return FaceRenderer(identity, triangles, config)
    except RenderUnavailable as exc:
        if backend == "egl":
            raise
        log.warning("%s; falling back to the much slower numpy rasteriser", exc)
        return SoftwareFaceRenderer(identity, triangles, config)


def _bar_width(size: int) -> int:
    return max(64, (size // 5) // 2 * 2)


def render_mp4(animation: Animation, out_path: Path | str, mode: str = "shaded", size: int = 512,
               progress: Progress | None = None, ground_truth: Animation | np.ndarray | None = None,
               config: VideoConfig | None = None) -> Path:
    """Render ``animation`` to an H.264 (yuv420p) + AAC MP4, frames streamed to the encoder.

    Args:
        animation: the sequence; its ``audio`` (if any) becomes the AAC track, aligned to frame 0 and
            padded or cut to ``T / fps``.
        mode: ``shaded | wireframe | side_by_side`` (the last needs ``ground_truth``).
        size: panel width and height in pixels (even).
        ground_truth: an :class:`Animation` or ``(T, N, 3)`` displacements from ``animation.identity``.
        progress: ``progress("render", fraction)``.
    Returns:
        ``out_path``.
    """
    if mode not in MODES:
        raise UserError(f"unknown render mode {mode!r}; choose one of {', '.join(MODES)}")
    if not isinstance(animation, Animation):
        raise UserError(f"expected an Animation, got {type(animation).__name__}")
    cfg = config or VideoConfig()
    try:
        rcfg = RenderConfig(**{**cfg.render.__dict__, "size": int(size)})
    except ValueError as exc:
        raise UserError(str(exc)) from exc
    out_path = Path(out_path)
    pred = animation.vertices()
    gt = None
    if mode == "side_by_side":
        if ground_truth is None:
            raise UserError("side_by_side mode needs ground truth (an animation or displacements)")
        gt = _ground_truth_vertices(animation, ground_truth)
        num_frames = min(len(pred), len(gt))
        pred, gt = pred[:num_frames], gt[:num_frames]
    num_frames = len(pred)
    width = rcfg.size * 3 + _bar_width(rcfg.size) if gt is not None else rcfg.size
    height = rcfg.size

    with open_renderer(animation.identity, animation.triangles, rcfg, cfg.backend) as renderer, \
            Mp4Writer(out_path, width, height, animation.fps, animation.audio, animation.sample_rate,
                      num_frames=num_frames, config=cfg.encoder) as writer:
        frames = _frames(renderer, pred, gt, mode, cfg, width, height)
        step = max(1, num_frames // 100)
        for k, frame in enumerate(frames):
            writer.write(frame)
            if progress is not None and (k % step == 0 or k == num_frames - 1):
                progress("render", (k + 1) / num_frames)
    log.info("rendered %d frames (%s, %dx%d) to %s", num_frames, mode, width, height, out_path)
    return out_path


def _frames(renderer: FaceRenderer | SoftwareFaceRenderer, pred: np.ndarray, gt: np.ndarray | None, mode: str, cfg: VideoConfig,
            width: int, height: int):  # -> Iterator[np.ndarray]
    """Yield ``(height, width, 3)`` uint8 frames one by one."""
    if gt is None:
        for v in pred:
            yield renderer.shaded(v, wireframe=mode == "wireframe")
        return
    size = renderer.config.size
    errors = np.linalg.norm(pred - gt, axis=-1)  # (T, N) mm
    vmax = cfg.error_max_mm or nice_ceiling(float(np.percentile(errors, 99)))
    lut = colormap_lut(cfg.colormap)
    frame = np.empty((height, width, 3), np.uint8)
    frame[:, 3 * size:] = colorbar_strip(width - 3 * size, height, vmax, cfg.colormap, renderer.config.background)
    blend = None
    if cfg.labels:
        blend = Blender(text_overlay(width, height, [(0.01, "prediction"), (size / width + 0.01, "ground truth"),
                                                     (2 * size / width + 0.01, "error")], max(8, size // 40)))
    for v_pred, v_gt, err in zip(pred, gt, errors):
        frame[:, :size] = renderer.shaded(v_pred)
        frame[:, size:2 * size] = renderer.shaded(v_gt)
        frame[:, 2 * size:3 * size] = renderer.colored(v_pred, map_errors(err, vmax, lut))
        yield blend(frame) if blend is not None else frame
