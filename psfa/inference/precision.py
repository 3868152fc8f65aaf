"""Which arithmetic the audio encoder runs in at inference: ``fp32`` or ``bf16``.

The audio encoder is ~97% of the inference FLOPs (its 2048-wide feed-forward). On CPUs with Intel AMX
(``amx_bf16``), oneDNN runs its matmuls in bfloat16 at about twice the fp32 speed; the audio codes are
cast back to fp32 before the decoder, which always runs in fp32. ``auto`` picks ``bf16`` exactly when
the CPU has AMX and the model is on the CPU; the output difference is measured by ``psfa bench speed``
(docs/benchmarks/speed). Training never uses this.
"""

from __future__ import annotations

import contextlib
from functools import lru_cache
from pathlib import Path

import torch

from psfa.errors import UserError

PRECISIONS = ("auto", "fp32", "bf16")

#: Frames per audio-encoder call. fp32: 128 keeps the feed-forward activations near the cache;
#: bf16: 256 (AMX tiles favour larger M). Measured in docs/benchmarks/speed (batch sweep).
BATCH_FRAMES = {"fp32": 128, "bf16": 256}


@lru_cache(maxsize=1)
def cpu_has_amx_bf16() -> bool:
    """True when /proc/cpuinfo lists ``amx_bf16`` (Linux; elsewhere False)."""
    try:
        text = Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return False
    return any(line.startswith("flags") and "amx_bf16" in line.split() for line in text.splitlines())


def resolve_precision(precision: str, device: torch.device | str = "cpu") -> str:
    """``auto`` / ``fp32`` / ``bf16`` -> ``fp32`` or ``bf16`` for a model on ``device``."""
    if precision not in PRECISIONS:
        raise UserError(f"unknown inference precision {precision!r}; one of {', '.join(PRECISIONS)}")
    if precision != "auto":
        return precision
    return "bf16" if torch.device(device).type == "cpu" and cpu_has_amx_bf16() else "fp32"


def autocast(precision: str, device: torch.device | str = "cpu"):
    """The context the audio encoder runs in: bf16 autocast, or nothing for fp32."""
    dev = torch.device(device)
    if resolve_precision(precision, dev) == "bf16":
        return torch.autocast(dev.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()
