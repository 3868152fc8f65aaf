from __future__ import annotations

import torch

from psfa.training.losses import MotionLossConfig, lip_loss, motion_loss, position_loss, velocity_loss


def test_losses_zero_on_identity_and_positive_otherwise():
    torch.manual_seed(0)
    y = torch.randn(2, 5, 10, 3)
    pairs = torch.tensor([[0, 1], [2, 3]])
    assert motion_loss(y, y, pairs).abs().max() == 0
    assert (motion_loss(y + 0.1 * torch.randn_like(y), y, pairs) > 0).all()


def test_velocity_ignores_constant_offset_position_does_not():
    y = torch.randn(1, 6, 4, 3)
    off = y + 2.0
    assert velocity_loss(off, y).item() < 1e-10
    assert abs(position_loss(off, y).item() - 12.0) < 1e-4  # 3 coords * 4 mm^2


def test_lip_loss_sees_lip_gap_not_common_motion():
    y = torch.zeros(1, 3, 4, 3)
    pairs = torch.tensor([[0, 1]])
    moved_together = y.clone()
    moved_together[:, :, [0, 1], 1] += 1.0
    opened = y.clone()
    opened[:, :, 0, 1] += 1.0
    assert lip_loss(moved_together, y, pairs).item() == 0
    assert lip_loss(opened, y, pairs).item() > 0


def test_weights_are_the_papers():
    c = MotionLossConfig()
    assert (c.motion_weight, c.lip_weight) == (5.0, 1.0)
