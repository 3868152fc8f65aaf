"""Static 2-D parts of a frame: the error colour map, its colour bar and panel labels (matplotlib Agg).

Everything here is drawn once per video; per frame only numpy blending runs.
"""

from __future__ import annotations

import numpy as np


def colormap_lut(name: str = "inferno", levels: int = 256) -> np.ndarray:
    """``(levels, 3)`` float32 RGB of a matplotlib colour map."""
    import matplotlib

    return np.asarray(matplotlib.colormaps[name](np.linspace(0.0, 1.0, levels))[:, :3], dtype=np.float32)


def map_errors(errors: np.ndarray, vmax: float, lut: np.ndarray) -> np.ndarray:
    """``(N,)`` errors in mm -> ``(N, 3)`` RGB by ``lut`` over [0, vmax] (clipped)."""
    idx = np.clip(errors / max(vmax, 1e-9), 0.0, 1.0) * (len(lut) - 1)
    return lut[idx.round().astype(np.int64)]


def nice_ceiling(value: float) -> float:
    """Round up to 1, 2, 2.5 or 5 times a power of ten (at least 0.1)."""
    value = max(float(value), 0.1)
    exp = np.floor(np.log10(value))
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        if m * 10**exp >= value - 1e-12:
            return float(m * 10**exp)
    return float(10 ** (exp + 1))


def _figure_rgba(width: int, height: int, draw) -> np.ndarray:  # draw: Callable[[Figure], None]
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    fig.patch.set_alpha(0.0)
    canvas = FigureCanvasAgg(fig)
    draw(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba(), dtype=np.uint8)[:height, :width].copy()


def colorbar_strip(width: int, height: int, vmax: float, lut_name: str, background: tuple[float, float, float],
                   label: str = "error (mm)") -> np.ndarray:
    """``(height, width, 3)`` uint8: a vertical colour bar from 0 to ``vmax`` mm with ticks."""
    import matplotlib
    from matplotlib.colorbar import ColorbarBase
    from matplotlib.colors import Normalize

    fg = "#e6e6e6"

    def draw(fig) -> None:
        fig.patch.set_alpha(1.0)
        fig.patch.set_facecolor(background)
        ax = fig.add_axes((0.12, 0.1, 0.22, 0.8))
        cb = ColorbarBase(ax, cmap=matplotlib.colormaps[lut_name], norm=Normalize(0.0, vmax), orientation="vertical")
        cb.set_label(label, color=fg, fontsize=max(7, height // 45))
        cb.ax.tick_params(colors=fg, labelsize=max(6, height // 50))
        cb.outline.set_edgecolor(fg)

    return _figure_rgba(width, height, draw)[..., :3]


def text_overlay(width: int, height: int, labels: list[tuple[float, str]], fontsize: int) -> np.ndarray:
    """``(height, width, 4)`` uint8 RGBA with white labels at the top, at x fractions of the width."""

    def draw(fig) -> None:
        for x, text in labels:
            fig.text(x, 0.985, text, color="white", fontsize=fontsize, ha="left", va="top",
                     bbox={"facecolor": (0, 0, 0, 0.35), "edgecolor": "none", "pad": 3})

    return _figure_rgba(width, height, draw)


class Blender:
    """Alpha-blends a fixed RGBA overlay onto frames, touching only the pixels it covers."""

    def __init__(self, overlay: np.ndarray) -> None:
        alpha = overlay[..., 3].astype(np.float32) / 255.0
        rows = np.flatnonzero(alpha.max(axis=1) > 0)
        self._rows = slice(int(rows[0]), int(rows[-1]) + 1) if rows.size else slice(0, 0)
        self._alpha = alpha[self._rows, :, None]
        self._rgb = overlay[self._rows, :, :3].astype(np.float32)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        """Blend in place; ``frame`` is ``(H, W, 3)`` uint8 of the overlay's size."""
        part = frame[self._rows].astype(np.float32)
        frame[self._rows] = (part * (1.0 - self._alpha) + self._rgb * self._alpha + 0.5).astype(np.uint8)
        return frame
