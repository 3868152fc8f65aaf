"""Offscreen rendering of mesh sequences and MP4 writing (pyrender on EGL, ffmpeg from imageio-ffmpeg).

``render_mp4(animation, out_path, mode="shaded" | "wireframe" | "side_by_side", size=512, ...)``.
"""

from __future__ import annotations

from psfa.render.gl import EGL_PACKAGES, RenderUnavailable


def render_mp4(*args, **kwargs):  # noqa: ANN002, ANN003 - see psfa.render.video.render_mp4
    """See :func:`psfa.render.video.render_mp4` (imported lazily: OpenGL must see EGL first)."""
    from psfa.render.video import render_mp4 as impl

    return impl(*args, **kwargs)


__all__ = ["EGL_PACKAGES", "RenderUnavailable", "render_mp4"]
