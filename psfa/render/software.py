"""A numpy rasteriser with the same camera, lighting and modes as the EGL renderer (fallback).

Used when EGL cannot start (no ``libEGL`` / Mesa). All triangles are rasterised at once: every
pixel of every triangle's bounding box becomes a candidate, barycentric coordinates decide coverage,
and the nearest candidate per pixel wins. Lighting is evaluated per vertex and interpolated
(Gouraud), as in the EGL shader; ``antialias="msaa"`` is treated as ``edges``. Slower than llvmpipe (see
docs/benchmarks/outputs.md) but needs nothing beyond numpy.
"""

from __future__ import annotations

import numpy as np

from psfa.geometry import vertex_normals
from psfa.render.scene import LIGHT_DIRECTIONS, RenderConfig, camera_matrices, smooth_silhouette


class SoftwareFaceRenderer:
    """Drop-in for :class:`psfa.render.scene.FaceRenderer` (``shaded``, ``colored``, ``close``)."""

    def __init__(self, identity: np.ndarray, triangles: np.ndarray, config: RenderConfig | None = None) -> None:
        self.config = cfg = config or RenderConfig()
        self._tri = np.asarray(triangles, dtype=np.int64)
        mvp, eye = camera_matrices(np.asarray(identity, np.float64), cfg)
        self._mvp, self._eye = mvp.astype(np.float64), eye.astype(np.float64)
        dirs = np.asarray(LIGHT_DIRECTIONS, np.float64)
        self._light_dirs = dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
        self._light_int = np.array([cfg.key, cfg.fill, cfg.rim])
        self._background = (np.asarray(cfg.background) * 255 + 0.5).astype(np.uint8)

    def _raster(self, vertices: np.ndarray):  # -> (pixel index, triangle, barycentrics (K, 3))
        s = self.config.size
        h = np.c_[vertices, np.ones(len(vertices))] @ self._mvp.T
        w = h[:, 3]
        sx = (h[:, 0] / w + 1) * 0.5 * s - 0.5  # pixel centres at integers
        sy = (h[:, 1] / w + 1) * 0.5 * s - 0.5
        depth = h[:, 2] / w
        tx, ty = sx[self._tri], sy[self._tri]  # (F, 3)
        x0 = np.clip(np.ceil(tx.min(1)), 0, s - 1).astype(np.int64)
        x1 = np.clip(np.floor(tx.max(1)), 0, s - 1).astype(np.int64)
        y0 = np.clip(np.ceil(ty.min(1)), 0, s - 1).astype(np.int64)
        y1 = np.clip(np.floor(ty.max(1)), 0, s - 1).astype(np.int64)
        bw, bh = np.maximum(x1 - x0 + 1, 0), np.maximum(y1 - y0 + 1, 0)
        counts = bw * bh
        tri = np.repeat(np.arange(len(self._tri)), counts)
        local = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        px = x0[tri] + local % bw[tri]
        py = y0[tri] + local // bw[tri]
        ax, ay = tx[tri, 0], ty[tri, 0]
        e1x, e1y = tx[tri, 1] - ax, ty[tri, 1] - ay
        e2x, e2y = tx[tri, 2] - ax, ty[tri, 2] - ay
        det = e1x * e2y - e2x * e1y
        det = np.where(np.abs(det) < 1e-12, np.nan, det)
        qx, qy = px - ax, py - ay
        b1 = (qx * e2y - e2x * qy) / det
        b2 = (e1x * qy - qx * e1y) / det
        b0 = 1 - b1 - b2
        inside = (b0 >= -1e-9) & (b1 >= -1e-9) & (b2 >= -1e-9)
        tri, px, py = tri[inside], px[inside], py[inside]
        bary = np.stack([b0[inside], b1[inside], b2[inside]], axis=1)
        z = (bary * depth[self._tri[tri]]).sum(1)  # NDC depth in [-1, 1]
        # z-buffer: per pixel keep the smallest (quantised depth, candidate) key with one minimum.at
        zq = np.clip((z + 1.0) * 0.5 * (1 << 24), 0, (1 << 24) - 1).astype(np.int64)
        key = (zq << 32) | np.arange(len(z), dtype=np.int64)
        pix = py * s + px
        buf = np.full(s * s, np.iinfo(np.int64).max, dtype=np.int64)
        np.minimum.at(buf, pix, key)
        hit = np.flatnonzero(buf != np.iinfo(np.int64).max)
        win = buf[hit] & 0xFFFFFFFF
        return hit, tri[win], bary[win]

    def _image(self, pix: np.ndarray, rgb: np.ndarray) -> np.ndarray:
        s = self.config.size
        img = np.empty((s * s, 3), np.uint8)
        img[:] = self._background
        img[pix] = (np.clip(rgb, 0, 1) * 255 + 0.5).astype(np.uint8)
        img = img.reshape(s, s, 3)
        return img if self.config.antialias == "none" else smooth_silhouette(img, self._background)

    def _vertex_colors(self, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lit colour per vertex, front and back side (Gouraud shading: lighting at the vertices)."""
        n = vertex_normals(v, self._tri)
        view = self._eye - v
        view /= np.linalg.norm(view, axis=1, keepdims=True)
        base = np.asarray(self.config.skin)
        out = []
        for side in (n, -n):
            lin = np.tile(base * self.config.ambient, (len(v), 1))
            for l_dir, inten in zip(self._light_dirs, self._light_int):
                ndl = side @ l_dir
                half = l_dir + view
                half /= np.linalg.norm(half, axis=1, keepdims=True)
                spec = np.maximum((side * half).sum(1), 0) ** 24 * 0.06 * (ndl >= 0)
                lin += inten * (np.maximum(ndl, 0)[:, None] * base + spec[:, None])
            out.append(np.clip(lin, 0, 1) ** (1 / 2.2))
        return out[0], out[1]

    def shaded(self, vertices: np.ndarray, wireframe: bool = False) -> np.ndarray:
        """``(N, 3)`` mm -> ``(size, size, 3)`` uint8, lit skin (optionally with the mesh edges)."""
        v = np.asarray(vertices, np.float64)
        pix, tri, bary = self._raster(v)
        front, back = self._vertex_colors(v)
        # a triangle seen from behind (winding flipped on screen) takes the back-side colours
        facing = self._facing(v)[tri]
        corners = self._tri[tri]
        rgb = np.where(facing[:, None], _interp(bary, front, corners), _interp(bary, back, corners))
        if wireframe:
            edge = self._edge_alpha(v, tri, bary) * self.config.wire_opacity
            rgb = rgb * (1 - edge[:, None]) + np.asarray(self.config.wire_color) * edge[:, None]
        return self._image(pix, rgb)

    def _facing(self, v: np.ndarray) -> np.ndarray:
        """``(F,)`` True where a triangle faces the camera (counter-clockwise in view)."""
        h = np.c_[v, np.ones(len(v))] @ self._mvp.T
        xy = h[:, :2] / h[:, 3:]
        t = xy[self._tri]
        # the projection flips y, so counter-clockwise triangles have a negative signed area on screen
        return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]) < 0

    def _edge_alpha(self, v: np.ndarray, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """About one pixel wide: barycentric distance to an edge in units of the triangle's pixel height."""
        s = self.config.size
        h = np.c_[v, np.ones(len(v))] @ self._mvp.T
        xy = h[:, :2] / h[:, 3:] * 0.5 * s
        t = xy[self._tri]  # (F, 3, 2)
        area2 = np.abs(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]))
        lengths = np.stack([np.linalg.norm(t[:, 2] - t[:, 1], axis=1), np.linalg.norm(t[:, 0] - t[:, 2], axis=1),
                            np.linalg.norm(t[:, 1] - t[:, 0], axis=1)], axis=1)
        heights = area2[:, None] / np.maximum(lengths, 1e-9)  # pixel distance from corner i to the edge opposite
        dist = (bary * heights[tri]).min(1)
        return np.clip(1.1 - dist, 0.0, 1.0)

    def colored(self, vertices: np.ndarray, colors: np.ndarray) -> np.ndarray:
        """Unlit per-vertex colours: ``(N, 3)`` mm and ``(N, 3)`` RGB in [0, 1] -> ``(size, size, 3)`` uint8."""
        pix, tri, bary = self._raster(np.asarray(vertices, np.float64))
        return self._image(pix, _interp(bary, np.asarray(colors, np.float64), self._tri[tri]))

    def close(self) -> None:
        pass

    def __enter__(self) -> SoftwareFaceRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _interp(bary: np.ndarray, values: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """``(K, 3)`` barycentrics, ``(N, C)`` per-vertex values, ``(K, 3)`` corner ids -> ``(K, C)``."""
    return (bary[:, 0:1] * values[corners[:, 0]] + bary[:, 1:2] * values[corners[:, 1]]
            + bary[:, 2:3] * values[corners[:, 2]])
