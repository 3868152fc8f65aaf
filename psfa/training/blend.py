"""Weight-space blends: a fine-tuned model with the base model it started from, and several fine-tunes.

Fine-tuning on one recording session fits that session (its mean pose, its lighting, the speaker's
mood that day) as well as the person. Keeping only a share of each weight's change, the way WiSE-FT
(Wortsman et al., "Robust fine-tuning of zero-shot models", CVPR 2022) interpolates a fine-tuned model
with its zero-shot start, is meant to trade fit to the enrollment session for robustness on other
sessions at no cost at inference time (one network, as before). Measured through the enroll protocol it
mostly shrinks the motion (docs/benchmarks/quality-enroll-weight-share), so ``fast`` keeps share 1.
"""

from __future__ import annotations

import torch

from psfa.models.joint import JointModel


def _check_same_architecture(a: dict, b: dict, message: str) -> None:
    """Raise ``ValueError(message)`` unless the state dicts ``a`` and ``b`` have the same tensor names and shapes."""
    if a.keys() != b.keys() or any(a[k].shape != v.shape for k, v in b.items()):
        raise ValueError(message)


def blend_weights(base: JointModel, tuned: JointModel, share: float) -> None:
    """Set ``tuned``'s floating-point tensors to ``base + share * (tuned - base)`` in place.

    Both models must have one architecture (a fine-tune keeps its base's). ``share`` 1 leaves ``tuned``
    as it is; 0 gives back the base's weights. Integer buffers (counters) are left alone.
    """
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"weight share must be within 0..1, got {share}")
    if share == 1.0:
        return
    start = base.state_dict()
    state = tuned.state_dict()
    _check_same_architecture(start, state, "the fine-tuned model and its base differ in architecture")
    with torch.no_grad():
        for name, value in state.items():
            if value.is_floating_point():
                origin = start[name].to(value.device)
                value.copy_(origin + share * (value - origin))


def average_weights(target: JointModel, others: list[JointModel]) -> None:
    """Set ``target``'s floating-point tensors to the mean over ``target`` and ``others`` in place.

    For fine-tunes of one base model (one architecture): a model soup (Wortsman et al., "Model soups",
    ICML 2022), meant to act like the mean of their outputs at the cost of one network. Measured on
    enroll fine-tunes it does not: their weight changes point different ways, so the mean lies nearer
    the base and moves less (docs/benchmarks/quality-enroll-ensemble). Integer buffers keep ``target``'s.
    """
    state = target.state_dict()
    parts = [m.state_dict() for m in others]
    for part in parts:
        _check_same_architecture(part, state, "the models to average differ in architecture")
    with torch.no_grad():
        for name, value in state.items():
            if value.is_floating_point():
                total = value.clone()
                for p in parts:
                    total += p[name].to(value.device)
                value.copy_(total / (1 + len(parts)))
