"""CPU / CUDA selection (no hard-coded devices)."""

from __future__ import annotations

import contextlib

import torch

from psfa.errors import UserError


def resolve_device(name: str | None = "auto") -> torch.device:
    """``auto`` -> CUDA when available else CPU; ``cpu``; ``cuda`` / ``cuda:N`` (error when absent)."""
    name = name or "auto"
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise UserError(f"device {name!r} requested but CUDA is not available; use --device cpu")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise UserError(f"unknown device {name!r}") from exc


@contextlib.contextmanager
def torch_threads(threads: int | None):
    """Run a block with ``threads`` intra-op threads (``None``: leave as is), restoring the old value.

    On a shared, oversubscribed CPU one thread is often several times faster than two: every small op
    ends in a barrier that waits for a descheduled thread.
    """
    if not threads:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(old)
