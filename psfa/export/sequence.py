"""Mesh sequences: one OBJ (text) or PLY (binary little-endian) per frame, in a zip.

Files are ``frame_000000.obj`` ... in mm, same vertex order and triangles in every frame (so tools
that import "mesh sequences" keep the connectivity). The zip holds exactly ``T`` mesh files.
"""

from __future__ import annotations

import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from psfa.export.animation import Animation, AnimationError


@dataclass(frozen=True)
class SequenceConfig:
    """Attributes:
        decimals: digits after the point in OBJ coordinates (mm; 4 = 0.1 micrometre).
        compresslevel: zlib level of the zip (1 fast .. 9 small).
    """

    decimals: int = 4
    compresslevel: int = 6


def _obj_writer(animation: Animation, config: SequenceConfig) -> Callable[[np.ndarray], bytes]:
    n = animation.num_vertices
    header = f"# psfa mesh sequence frame, topology {animation.topology}, units mm\n".encode()
    faces = "".join(f"f {a} {b} {c}\n" for a, b, c in (animation.triangles + 1)).encode()
    line = f"v %.{config.decimals}f %.{config.decimals}f %.{config.decimals}f\n"
    template = line * n

    def encode(vertices: np.ndarray) -> bytes:
        return header + (template % tuple(vertices.astype(np.float64).ravel())).encode() + faces

    return encode


def _ply_writer(animation: Animation, config: SequenceConfig) -> Callable[[np.ndarray], bytes]:
    n, f = animation.num_vertices, len(animation.triangles)
    header = ("ply\nformat binary_little_endian 1.0\n"
              f"comment psfa mesh sequence frame, topology {animation.topology}, units mm\n"
              f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {f}\nproperty list uchar int vertex_indices\nend_header\n").encode("ascii")
    face_rec = np.zeros(f, dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_rec["n"] = 3
    face_rec["idx"] = animation.triangles
    faces = face_rec.tobytes()

    def encode(vertices: np.ndarray) -> bytes:
        return header + np.ascontiguousarray(vertices, dtype="<f4").tobytes() + faces

    return encode


def frame_name(index: int, fmt: str) -> str:
    return f"frame_{index:06d}.{fmt}"


def write_sequence_zip(animation: Animation, out_path: Path | str, fmt: str,
                       config: SequenceConfig | None = None) -> Path:
    """Write every frame (``identity + displacements[t]``) as ``fmt`` (``obj | ply``) into a zip."""
    cfg = config or SequenceConfig()
    if fmt not in ("obj", "ply"):
        raise AnimationError(f"mesh sequence format must be obj or ply, got {fmt!r}")
    encode = (_obj_writer if fmt == "obj" else _ply_writer)(animation, cfg)
    out = Path(out_path)
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=cfg.compresslevel) as z:
        for t in range(animation.num_frames):
            z.writestr(frame_name(t, fmt), encode(animation.vertices(t)))
    return out
