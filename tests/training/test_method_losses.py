from __future__ import annotations

import torch

from psfa.training.losses import MotionLossConfig, closure_loss, lip_loss, motion_loss, position_loss, velocity_loss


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
    assert (c.motion_weight, c.lip_weight, c.closure_weight) == (5.0, 1.0, 0.0)


def _lips(gaps: list[float]) -> torch.Tensor:
    """(1, T, 6, 3) displacements whose three central lip pairs (rows 1-3 of the pairs below) open by ``gaps``."""
    y = torch.zeros(1, len(gaps), 6, 3)
    y[0, :, [1, 2, 3], 1] = torch.tensor(gaps)[:, None]  # upper lips up; lower lips (4, 5, 0) stay
    return y


PAIRS = torch.tensor([[5, 5], [1, 4], [2, 5], [3, 0], [5, 5]])  # 5 pairs; the central ones are rows 1..3


def test_closure_loss_penalises_only_a_wider_gap_on_closed_frames():
    target = _lips([0.0, 0.0, 4.0])
    closed = torch.tensor([[1.0, 1.0, 0.0]])
    assert closure_loss(_lips([0.0, -1.0, 9.0]), target, PAIRS, closed).item() == 0  # tighter, or open frame
    wide = _lips([2.0, 0.0, 4.0])
    assert abs(closure_loss(wide, target, PAIRS, closed).item() - 2.0) < 1e-6  # (2 mm)^2 over 2 closed frames
    assert closure_loss(wide, target, PAIRS, torch.zeros(1, 3)).item() == 0  # no closed frame: nothing
    wide.requires_grad_(True)
    closure_loss(wide, target, PAIRS, closed).backward()
    assert wide.grad[0, 0, 1, 1] > 0  # descending the gradient lowers the upper lip, closing the mouth


def test_motion_loss_adds_the_closure_term_only_when_weighted():
    target, pred = _lips([0.0, 0.0]), _lips([3.0, 0.0])
    closed = torch.ones(1, 2)
    plain = motion_loss(pred, target, PAIRS, MotionLossConfig(), closed)
    weighted = motion_loss(pred, target, PAIRS, MotionLossConfig(closure_weight=2.0), closed)
    assert abs((weighted - plain).item() - 2.0 * 9.0 / 2) < 1e-5
    assert torch.equal(motion_loss(pred, target, PAIRS, MotionLossConfig(closure_weight=2.0)), plain)
