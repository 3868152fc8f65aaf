"""Two-pass style swapping and the joint loss on one :class:`psfa.data.sampler.PairBatch`.

Notation (paper): window i has style p, window j style q; ``L = H + T`` frames, the first H = 8 are
history for the causal decoder, losses cover the last T.

Pass 1 (decomposition): ``s_p = E_S(M_i)``, ``s_q = E_S(M_j)``, ``C_i = E_C(M_i)``, ``C_j = E_C(M_j)``;
reconstructions ``D(s_p, C_i) -> M_i`` and ``D(s_q, C_j) -> M_j`` (L_rec); swaps ``D(s_q, C_i) -> target_i``
and ``D(s_p, C_j) -> target_j`` (L_swp; the target is the other subject's DTW-aligned recording of the
same sentence, or the input itself when p == q).
Pass 2: the swapped outputs, left-padded with the target's first H frames, are re-encoded to
``s'_q, C'_i`` and ``s'_p, C'_j``; swapping back ``D(s'_p, C'_i) -> M_i``, ``D(s'_q, C'_j) -> M_j`` (L_cyc).
Audio path: the same with ``A = E_A(X)`` in place of C, reusing the pass-1 codes for rec / swap and the
pass-2 codes for the cycle. One optimiser over everything, nothing detached.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch

from psfa.models.joint import JointModel
from psfa.training.losses import motion_loss
from psfa.training.presets import TrainConfig


@dataclass
class SwapOutputs:
    """Everything pass 1 / pass 2 produced (``(B, T, N, 3)`` motions, ``(B, S)`` codes; None if skipped)."""

    style_p: torch.Tensor | None
    style_q: torch.Tensor | None
    rec_i: torch.Tensor
    rec_j: torch.Tensor
    swap_i: torch.Tensor | None
    swap_j: torch.Tensor | None
    pass2_input_i: torch.Tensor | None
    pass2_input_j: torch.Tensor | None
    style2_p: torch.Tensor | None
    style2_q: torch.Tensor | None
    cyc_i: torch.Tensor | None
    cyc_j: torch.Tensor | None
    audio_rec_i: torch.Tensor
    audio_rec_j: torch.Tensor
    audio_swap_i: torch.Tensor | None
    audio_swap_j: torch.Tensor | None
    audio_cyc_i: torch.Tensor | None
    audio_cyc_j: torch.Tensor | None


def _cat(*xs: torch.Tensor) -> torch.Tensor:
    return torch.cat(xs, dim=0)


def two_pass_forward(model: JointModel, batch, config: TrainConfig) -> SwapOutputs:
    """Run both passes and the audio path on a PairBatch (see the module docstring)."""
    dec = model.decomposition
    h = model.history
    mi, mj = batch.motion_i, batch.motion_j
    b = mi.shape[0]
    w = config.losses
    need_swap = dec.has_style and (w.swp or w.swp_audio or config.two_pass)
    two_pass = dec.has_style and config.two_pass

    styles = dec.style(_cat(mi, mj), subject=_cat(batch.subject_i, batch.subject_j))
    s_p, s_q = (styles[:b], styles[b:]) if styles is not None else (None, None)
    content = dec.content(_cat(mi, mj))
    c_i, c_j = content[:b], content[b:]
    audio = model.audio(_cat(batch.audio_i, batch.audio_j))
    a_i, a_j = audio[:b], audio[b:]

    # Pass 1: reconstructions and swaps of the decomposition network and the audio path in one call.
    codes = [c_i, c_j, a_i, a_j]
    style_in = [s_p, s_q, s_p, s_q]
    if need_swap:
        codes += [c_i, c_j, a_i, a_j]
        style_in += [s_q, s_p, s_q, s_p]
    # has_style: the styles (and so style_in) are set
    out = dec.decode(_cat(*codes), _cat(*cast(list[torch.Tensor], style_in)) if dec.has_style else None).split(b)
    rec_i, rec_j, arec_i, arec_j = out[:4]
    swap_i = swap_j = aswap_i = aswap_j = None
    if need_swap:
        swap_i, swap_j, aswap_i, aswap_j = out[4:8]

    p2_i = p2_j = s2_p = s2_q = cyc_i = cyc_j = acyc_i = acyc_j = None
    if two_pass:
        assert swap_i is not None and swap_j is not None  # two_pass implies need_swap
        p2_i = torch.cat([batch.target_i[:, :h], swap_i], dim=1)  # sentence of i in style q
        p2_j = torch.cat([batch.target_j[:, :h], swap_j], dim=1)  # sentence of j in style p
        styles2 = dec.style(_cat(p2_i, p2_j), subject=_cat(batch.subject_j, batch.subject_i))
        assert styles2 is not None  # two_pass implies has_style
        s2_q, s2_p = styles2[:b], styles2[b:]
        content2 = dec.content(_cat(p2_i, p2_j))
        c2_i, c2_j = content2[:b], content2[b:]
        out2 = dec.decode(_cat(c2_i, c2_j, a_i, a_j), _cat(s2_p, s2_q, s2_p, s2_q)).split(b)
        cyc_i, cyc_j, acyc_i, acyc_j = out2
    return SwapOutputs(s_p, s_q, rec_i, rec_j, swap_i, swap_j, p2_i, p2_j, s2_p, s2_q, cyc_i, cyc_j,
                       arec_i, arec_j, aswap_i, aswap_j, acyc_i, acyc_j)


def joint_loss(outputs: SwapOutputs, batch, config: TrainConfig, lip_pairs: torch.Tensor,
               history: int) -> tuple[torch.Tensor, dict[str, float]]:
    """L_joint = the six weighted terms; returns the total and the unweighted terms as floats."""
    h = history
    mi, mj = batch.motion_i[:, h:], batch.motion_j[:, h:]
    ti, tj = batch.target_i[:, h:], batch.target_j[:, h:]
    w = config.losses

    def closed(mask):  # the closed-lip frames of a target (None: no closure term)
        return mask[:, h:] if mask is not None else None

    own = (closed(batch.closed_i), closed(batch.closed_j))
    other = (closed(batch.closed_ti), closed(batch.closed_tj))

    def pair(a, ta, bb, tb, closed_ab, mask=None):
        v = torch.cat([motion_loss(a, ta, lip_pairs, config.motion, closed_ab[0]),
                       motion_loss(bb, tb, lip_pairs, config.motion, closed_ab[1])])
        if mask is None:
            return v.mean()
        m = torch.cat([mask, mask]).to(v.dtype)
        return (v * m).sum() / m.sum().clamp(min=1.0)

    swap_mask = None if config.use_pq else batch.same_style
    terms: dict[str, torch.Tensor] = {
        "rec": pair(outputs.rec_i, mi, outputs.rec_j, mj, own),
        "rec_audio": pair(outputs.audio_rec_i, mi, outputs.audio_rec_j, mj, own),
    }
    if outputs.swap_i is not None:
        terms["swp"] = pair(outputs.swap_i, ti, outputs.swap_j, tj, other, swap_mask)
        terms["swp_audio"] = pair(outputs.audio_swap_i, ti, outputs.audio_swap_j, tj, other, swap_mask)
    if outputs.cyc_i is not None:
        terms["cyc"] = pair(outputs.cyc_i, mi, outputs.cyc_j, mj, own)
        terms["cyc_audio"] = pair(outputs.audio_cyc_i, mi, outputs.audio_cyc_j, mj, own)
    total = sum(getattr(w, k) * v for k, v in terms.items() if getattr(w, k))
    parts = {k: float(v.detach()) for k, v in terms.items()}
    parts["total"] = float(total.detach())
    return total, parts


def train_step(model: JointModel, batch, config: TrainConfig, optimizer: torch.optim.Optimizer,
               lip_pairs: torch.Tensor) -> dict[str, float]:
    """One optimiser step of joint training; returns the loss terms."""
    model.train()
    optimizer.zero_grad(set_to_none=True)
    total, parts = joint_loss(two_pass_forward(model, batch, config), batch, config, lip_pairs, model.history)
    total.backward()
    limit = config.grad_clip if config.grad_clip is not None else float("inf")  # inf: measured, not clipped
    parts["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(model.parameters(), limit))  # skips frozen ones
    optimizer.step()
    return parts
