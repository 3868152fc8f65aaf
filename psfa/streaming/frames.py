"""The binary frame messages of ``WS /v1/stream``.

One WebSocket binary message per video frame, little-endian::

    offset  size  field
    0       4     uint32   frame index t (25 fps, from 0)
    4       4     float32  timestamp t / 25 in seconds of the stream's audio
    8       2     uint16   dtype code: 1 = float16, 2 = float32
    10      2     uint16   payload kind: 0 = vertex displacements, 1 = ARKit weights
    12      ...           kind 0: displacements (N, 3) in mm, row-major, in that dtype
                          kind 1: the 52 ARKit blendshape weights in [0, 1], Apple's order
                          (``names`` of the start message), in that dtype

N is the ``num_vertices`` of the start message; the header keeps the payload 4-byte aligned, so a
browser reads it with ``new Float32Array(buffer, 12)`` (or a Float16Array / a half-float decoder).
"""

from __future__ import annotations

import struct

import numpy as np

HEADER = struct.Struct("<IfHH")
HEADER_BYTES = HEADER.size
DTYPES = {"float16": 1, "float32": 2}
_NUMPY = {1: np.float16, 2: np.float32}
KINDS = {"vertices": 0, "arkit": 1}
"""What a stream sends per frame (``"output"`` of the start message) -> the header's kind code."""
ARKIT_VALUES = 52


def encode_frame(index: int, timestamp_s: float, values: np.ndarray, dtype: str = "float16",
                 kind: str = "vertices") -> bytes:
    """``values`` (displacements ``(N, 3)`` mm, or ``(52,)`` ARKit weights) -> one binary message."""
    code = DTYPES[dtype]
    return HEADER.pack(int(index), float(timestamp_s), code, KINDS[kind]) + \
        np.ascontiguousarray(values, dtype=_NUMPY[code]).astype("<" + np.dtype(_NUMPY[code]).str[1:]).tobytes()


def frame_kind(message: bytes) -> str:
    """``vertices`` or ``arkit``: what a binary message carries."""
    if len(message) < HEADER_BYTES:
        raise ValueError(f"a frame message has at least {HEADER_BYTES} bytes, got {len(message)}")
    code = HEADER.unpack_from(message)[3]
    for name, c in KINDS.items():
        if c == code:
            return name
    raise ValueError(f"unknown payload kind {code}")


def decode_frame(message: bytes) -> tuple[int, float, np.ndarray]:
    """One binary message -> ``(index, timestamp_s, values)``: displacements ``(N, 3)`` float32 mm, or
    for an ARKit stream the ``(52,)`` float32 weights."""
    kind = frame_kind(message)
    index, ts, code, _ = HEADER.unpack_from(message)
    if code not in _NUMPY:
        raise ValueError(f"unknown dtype code {code}")
    values = np.frombuffer(message, dtype=np.dtype(_NUMPY[code]).newbyteorder("<"), offset=HEADER_BYTES)
    if kind == "arkit":
        if values.size != ARKIT_VALUES:
            raise ValueError(f"an ARKit frame holds {ARKIT_VALUES} weights, got {values.size}")
        return index, ts, values.astype(np.float32)
    if values.size % 3:
        raise ValueError("the payload is not a whole number of (x, y, z) vertices")
    return index, ts, values.reshape(-1, 3).astype(np.float32)
