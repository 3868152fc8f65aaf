"""Per-frame motion losses of the paper (position, motion (velocity), lip) and a bilabial closure term.

The paper's three are sums over vertices (or lip pairs) of squared mm errors, divided by the vertex count N
(a global constant, so the paper's relative weights are kept and values read as mm^2 per vertex),
then averaged over frames. Each returns ``(B,)`` per-sample values so callers can mask samples.

The closure term (not in the paper; off in ``paper``) is one-sided: on the frames where the target's
lips are closed (a ``(B, T)`` mask from :meth:`psfa.data.sampler.PairSampler`), it penalises a predicted
lip gap wider than the target's, in mm^2. Mean-squared regression of uncertain audio averages a
closure with the open frames around it, so without it the predicted mouth rarely shuts on /p b m/.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from psfa.topology.base import centre_lip_pairs


@dataclass(frozen=True)
class MotionLossConfig:
    """lambda_m = 5 (motion), lambda_l = 1 (lip), paper section 4; the closure term is ours (0: off)."""

    motion_weight: float = 5.0
    lip_weight: float = 1.0
    closure_weight: float = 0.0
    closure_level: float = 0.25
    """A frame counts as closed where its clip's lip gap is below p5 + level x (median - p5)."""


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


def closure_loss(pred: torch.Tensor, target: torch.Tensor, lip_pairs: torch.Tensor,
                 closed: torch.Tensor) -> torch.Tensor:
    """Mean over the ``closed (B, T)`` frames of relu(predicted gap - target gap)^2; ``(B,)``, 0 if none.

    The gap is the mean vertical distance of the central lip pairs; the identity cancels in the
    difference, so displacements suffice.
    """
    centre = centre_lip_pairs(lip_pairs)
    up, lo = centre[:, 0], centre[:, 1]
    gap_p = (pred[:, :, up, 1] - pred[:, :, lo, 1]).mean(dim=-1)
    gap_t = (target[:, :, up, 1] - target[:, :, lo, 1]).mean(dim=-1)
    mask = closed.to(pred.dtype)
    return (torch.relu(gap_p - gap_t).pow(2) * mask).sum(dim=1) / mask.sum(dim=1).clamp(min=1.0)


def motion_loss(pred: torch.Tensor, target: torch.Tensor, lip_pairs: torch.Tensor,
                config: MotionLossConfig = MotionLossConfig(), closed: torch.Tensor | None = None) -> torch.Tensor:
    """Position + lambda_m * motion + lambda_l * lip (+ closure weight * closure on ``closed``), ``(B,)``."""
    out = position_loss(pred, target)
    if config.motion_weight:
        out = out + config.motion_weight * velocity_loss(pred, target)
    if config.lip_weight:
        out = out + config.lip_weight * lip_loss(pred, target, lip_pairs)
    if config.closure_weight and closed is not None:
        out = out + config.closure_weight * closure_loss(pred, target, lip_pairs, closed)
    return out
