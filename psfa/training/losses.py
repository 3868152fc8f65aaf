"""Per-frame motion losses of the paper: position, motion (velocity) and lip losses.

All three are sums over vertices (or lip pairs) of squared mm errors, divided by the vertex count N
(a global constant, so the paper's relative weights are kept and values read as mm^2 per vertex),
then averaged over frames. Each returns ``(B,)`` per-sample values so callers can mask samples.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class MotionLossConfig:
    """lambda_m = 5 (motion), lambda_l = 1 (lip), paper section 4."""

    motion_weight: float = 5.0
    lip_weight: float = 1.0


def position_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(B, T, N, 3)`` x2 -> ``(B,)`` mean over frames of sum_v ||y - y^||^2 / N."""
    return (pred - target).pow(2).sum(dim=(-1, -2)).mean(dim=1) / pred.shape[-2]


def velocity_loss(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Backward differences along time; ``(B,)``. Zero for single-frame inputs."""
    if pred.shape[1] < 2:
        return pred.new_zeros(pred.shape[0])
    return position_loss(pred[:, 1:] - pred[:, :-1], target[:, 1:] - target[:, :-1])


def lip_loss(pred: torch.Tensor, target: torch.Tensor, lip_pairs: torch.Tensor) -> torch.Tensor:
    """Error of the upper-to-lower inner-lip vectors of ``lip_pairs (K, 2)``; ``(B,)``."""
    up, lo = lip_pairs[:, 0], lip_pairs[:, 1]
    dp = pred[:, :, up] - pred[:, :, lo]
    dt = target[:, :, up] - target[:, :, lo]
    return (dp - dt).pow(2).sum(dim=(-1, -2)).mean(dim=1) / pred.shape[-2]


def motion_loss(pred: torch.Tensor, target: torch.Tensor, lip_pairs: torch.Tensor,
                config: MotionLossConfig = MotionLossConfig()) -> torch.Tensor:
    """Position + lambda_m * motion + lambda_l * lip, ``(B,)``."""
    out = position_loss(pred, target)
    if config.motion_weight:
        out = out + config.motion_weight * velocity_loss(pred, target)
    if config.lip_weight:
        out = out + config.lip_weight * lip_loss(pred, target, lip_pairs)
    return out
