"""Two-pass swap wiring with fixed weights (eval mode, no dropout)."""

from __future__ import annotations

import pytest
import torch

from psfa.models import build_model
from psfa.training.presets import LossWeights, TrainConfig, apply_ablation, get_preset
from psfa.training.step import joint_loss, two_pass_forward


@pytest.fixture(scope="module")
def model(topology):
    torch.manual_seed(0)
    return build_model(get_preset("tiny").model, topology.template, topology.triangles).eval()


def test_swapping_style_codes_swaps_what_the_decoder_gets(model, make_batch):
    cfg = get_preset("tiny")
    batch = make_batch()
    calls = []
    hook = model.decomposition.decoder.register_forward_hook(lambda m, args, out: calls.append((args, out)))
    content_inputs = []
    hook2 = model.decomposition.content_encoder.register_forward_hook(lambda m, args, out: content_inputs.append(args[0]))
    try:
        with torch.no_grad():
            out = two_pass_forward(model, batch, cfg)
    finally:
        hook.remove()
        hook2.remove()
    dec = model.decomposition
    with torch.no_grad():
        s_p, s_q = dec.style(batch.motion_i), dec.style(batch.motion_j)
        c_i, c_j = dec.content(batch.motion_i), dec.content(batch.motion_j)
        torch.testing.assert_close(out.style_p, s_p)
        torch.testing.assert_close(out.style_q, s_q)
        # pass 1: reconstruction keeps own style, swap uses the other's
        torch.testing.assert_close(out.rec_i, dec.decode(c_i, s_p))
        torch.testing.assert_close(out.swap_i, dec.decode(c_i, s_q))
        torch.testing.assert_close(out.swap_j, dec.decode(c_j, s_p))
        a_i = model.audio(batch.audio_i)
        torch.testing.assert_close(out.audio_swap_i, dec.decode(a_i, s_q))
    # the decoder's first call got styles (s_p, s_q, s_p, s_q, s_q, s_p, s_q, s_p) in that order
    (codes, styles), _ = calls[0]
    b = batch.motion_i.shape[0]
    parts = styles.split(b)
    for got, want in zip(parts, [s_p, s_q, s_p, s_q, s_q, s_p, s_q, s_p]):
        torch.testing.assert_close(got, want)
    # pass 2 re-encodes the pass-1 outputs, left-padded with the target's first H frames
    h = model.history
    torch.testing.assert_close(out.pass2_input_i[:, h:], out.swap_i)
    torch.testing.assert_close(out.pass2_input_i[:, :h], batch.target_i[:, :h])
    torch.testing.assert_close(content_inputs[1], torch.cat([out.pass2_input_i, out.pass2_input_j]) / dec.motion_scale)
    with torch.no_grad():
        torch.testing.assert_close(out.style2_q, dec.style(out.pass2_input_i))
        torch.testing.assert_close(out.cyc_i, dec.decode(dec.content(out.pass2_input_i), dec.style(out.pass2_input_j)))


def test_loss_terms_follow_weights_and_ablations(model, make_batch):
    batch = make_batch()
    cfg = get_preset("tiny")
    with torch.no_grad():
        total, parts = joint_loss(two_pass_forward(model, batch, cfg), batch, cfg,
                                  torch.tensor([[0, 1]]), model.history)
    w = LossWeights()
    expect = sum(getattr(w, k) * parts[k] for k in ("rec", "swp", "cyc", "rec_audio", "swp_audio", "cyc_audio"))
    assert abs(parts["total"] - expect) < 1e-3 * expect
    naive = apply_ablation(cfg, "naive-style-encoder")
    with torch.no_grad():
        out = two_pass_forward(model, batch, naive)
    assert out.swap_i is None and out.cyc_i is None
    ntp = apply_ablation(cfg, "no-two-pass")
    with torch.no_grad():
        out = two_pass_forward(model, batch, ntp)
    assert out.swap_i is not None and out.cyc_i is None


def test_closure_masks_reach_every_term_only_when_weighted(model, make_batch, topology):
    from dataclasses import replace

    batch = make_batch()
    pairs = torch.as_tensor(topology.lip_pairs)
    plain = get_preset("tiny")
    closing = replace(plain, motion=replace(plain.motion, closure_weight=10.0))
    with torch.no_grad():
        out = two_pass_forward(model, batch, plain)
        _, without_masks = joint_loss(out, batch, closing, pairs, model.history)
        masked = replace(batch, **{k: torch.ones(batch.motion_i.shape[:2])
                                   for k in ("closed_i", "closed_j", "closed_ti", "closed_tj")})
        _, base = joint_loss(out, masked, plain, pairs, model.history)
        _, closed = joint_loss(out, masked, closing, pairs, model.history)
    assert without_masks == base  # no masks in the batch: the term is skipped
    assert all(closed[k] > base[k] for k in ("rec", "swp", "cyc", "rec_audio", "swp_audio", "cyc_audio"))


def test_every_ablation_preset_exists_and_differs_from_paper():
    from psfa.training.presets import ABLATIONS

    paper = get_preset("paper")
    for name in ABLATIONS:
        cfg = get_preset(name)
        assert isinstance(cfg, TrainConfig) and cfg != paper
    assert get_preset("baseline").model.decomposition.style_mode == "none"
    assert get_preset("style-embedding").model.decomposition.style_mode == "embedding"
    assert get_preset("no-pq").use_pq is False
    p = get_preset("paper")
    assert (p.lr, p.epochs, p.decay_after, p.decay, p.lr_floor, p.window, p.hop) == (1e-4, 50, 30, 0.9, 0.1, 20, 5)
