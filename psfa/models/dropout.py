"""Inverted dropout whose mask costs a third of ``nn.Dropout``'s on the CPU.

``nn.Dropout`` draws one Bernoulli sample per element (``aten::bernoulli_``): 20% of a `paper` training
step and 10% of a `base` / `fast` one on the 2-core development CPU (docs/benchmarks/speed/train_profile).
:class:`ByteDropout` draws 64-bit random words instead, one per eight elements, and keeps an element
when the low 7 bits of its byte reach a threshold; the top byte of each word is uniform only over
0..127, which is why 7 bits are used. The drop probability is therefore ``round(p * 128) / 128``
(0.1 -> 0.1016) and the kept values are scaled by ``1 / (1 - that)``, so the expectation is unchanged.
Forward + backward on a (448, 64, 256) activation: 67 ms against 183 ms on that CPU. The random
stream is torch's default generator: seeded runs stay deterministic.

:func:`use_byte_dropout` swaps every ``nn.Dropout`` of a module tree (the transformer layers' and the
decoder's) for one; attention-weight dropout inside ``nn.MultiheadAttention`` is a float argument,
not a module, and stays as it is.
"""

from __future__ import annotations

import torch
from torch import nn

_LEVELS = 128  # 7 random bits per element


class ByteDropout(nn.Module):
    """``(...)`` -> same shape; in training, zeros ``round(p * 128) / 128`` of the elements."""

    def __init__(self, p: float) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.requested_p = p
        self.threshold = int(round(p * _LEVELS))
        self.p = self.threshold / _LEVELS
        """The drop probability actually applied."""
        self.scale = 1.0 / (1.0 - self.p)

    def keep_mask(self, x: torch.Tensor) -> torch.Tensor:
        """A bool tensor like ``x``: True where the element is kept."""
        n = x.numel()
        words = torch.empty((n + 7) // 8, dtype=torch.int64, device=x.device).random_()
        return (words.view(torch.uint8)[:n].view(x.shape) & (_LEVELS - 1)) >= self.threshold

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.threshold == 0:
            return x
        return x * (self.keep_mask(x).to(x.dtype) * self.scale)

    def extra_repr(self) -> str:
        return f"p={self.p:.4f}"


def _swap(module: nn.Module, kinds: tuple[type, ...], make) -> nn.Module:
    """Replace (in place) every submodule of ``module`` that is one of ``kinds`` by ``make(child)``."""
    for name, child in list(module.named_children()):
        if isinstance(child, kinds):
            setattr(module, name, make(child))
        else:
            _swap(child, kinds, make)
    return module


def use_byte_dropout(module: nn.Module) -> nn.Module:
    """Replace every ``nn.Dropout`` under ``module`` (in place) by a :class:`ByteDropout`; returns it."""
    return _swap(module, (nn.Dropout,), lambda child: ByteDropout(child.p))


def use_torch_dropout(module: nn.Module) -> nn.Module:
    """The inverse of :func:`use_byte_dropout` (``nn.Dropout`` of the requested p): the baseline the
    training profile compares against."""
    return _swap(module, (ByteDropout,), lambda child: nn.Dropout(child.requested_p))


def set_dropout(module: nn.Module, p: float) -> nn.Module:
    """Every dropout of ``module`` (in place) at drop probability ``p``: the dropout modules become
    :class:`ByteDropout` of ``p`` and attention-weight dropout takes ``p`` too; returns it. For a
    fine-tune that should regularise more (or less) than the network it starts from was trained with."""
    _swap(module, (nn.Dropout, ByteDropout), lambda child: ByteDropout(p))
    for m in module.modules():
        if isinstance(m, nn.MultiheadAttention):
            m.dropout = p
    return module
