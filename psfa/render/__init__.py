"""Offscreen rendering of mesh sequences and MP4 writing (EGL via pyrender's platform, ffmpeg from imageio-ffmpeg).

``render_mp4(animation, out_path, mode="shaded" | "wireframe" | "side_by_side", size=512, ...)``.
OpenGL is imported only when a video is rendered, after ``PYOPENGL_PLATFORM=egl`` is chosen.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from psfa.export.animation import Animation
from psfa.render.gl import EGL_PACKAGES, RenderUnavailable
from psfa.render.video import VideoConfig
from psfa.render.video import render_mp4 as _render_mp4


def render_mp4(animation: Animation, out_path: Path | str, mode: str = "shaded", size: int = 512,
               progress: Callable[[str, float], None] | None = None,
               ground_truth: Animation | np.ndarray | None = None, config: VideoConfig | None = None) -> Path:
    """Render to an H.264 + AAC MP4; see :func:`psfa.render.video.render_mp4`."""
    return _render_mp4(animation, out_path, mode=mode, size=size, progress=progress, ground_truth=ground_truth,
                       config=config)


__all__ = ["EGL_PACKAGES", "RenderUnavailable", "render_mp4"]
