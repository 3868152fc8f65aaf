"""Training configurations and the one registry of presets by name.

``paper`` is the paper's Tables 2-5 and schedule; ``fast`` fine-tunes the shipped base model (same
network with a 256-wide transformer feed-forward) on a subject plus replayed auxiliary clips; ``base``
trains that base network from scratch on the synthetic corpus; ``tiny`` is for tests. The ablations of
the paper are ``paper`` with one switch changed (:func:`apply_ablation` applies them to any preset).
"""

from __future__ import annotations

import dataclasses
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from psfa.audio.augment import AugmentConfig
from psfa.errors import UserError
from psfa.models.audio_encoder import AudioEncoderConfig
from psfa.models.decoder import DecoderConfig
from psfa.models.decomposition import DecompositionConfig
from psfa.models.joint import ModelConfig
from psfa.models.spiral import SpiralEncoderConfig
from psfa.training.losses import MotionLossConfig


@dataclass(frozen=True)
class LossWeights:
    """Paper: L_rec 1, L_swp 3, L_cyc 1; audio path L_rec^A 2, L_swp^A 6, L_cyc^A 2."""

    rec: float = 1.0
    swp: float = 3.0
    cyc: float = 1.0
    rec_audio: float = 2.0
    swp_audio: float = 6.0
    cyc_audio: float = 2.0


@dataclass(frozen=True)
class TrainConfig:
    """One training run. ``epochs`` over the sampler; ``max_steps`` / ``max_seconds`` cap it."""

    name: str = "paper"
    model: ModelConfig = field(default_factory=ModelConfig)
    featurizer: str = "logmel"
    losses: LossWeights = field(default_factory=LossWeights)
    motion: MotionLossConfig = field(default_factory=MotionLossConfig)
    two_pass: bool = True
    """Run pass 2 (re-encode pass-1 outputs, swap back); off in ``no-two-pass``."""
    use_pq: bool = True
    """Supervise swaps with the other subject's aligned recording (p != q); off in ``no-pq``."""
    subject_only: bool = False
    """Train on the subject's clips only (``baseline``)."""
    init: str = "scratch"
    """``scratch`` or ``base`` (fine-tune the base model)."""
    epochs: int = 50
    lr: float = 1e-4
    decay_after: int = 30
    """Multiply the lr by ``decay`` per epoch after this epoch, down to ``lr_floor`` x lr."""
    decay: float = 0.9
    lr_floor: float = 0.1
    anneal_to: float = 1.0
    """The lr multiplier reached at the last planned step, linearly from 1 at the first (1: constant);
    multiplies the per-epoch schedule. For step-budgeted fine-tunes (``max_steps``)."""
    batch_pairs: int = 8
    window: int = 20
    hop: int = 5
    max_steps: int | None = None
    max_seconds: float | None = None
    pca_frames: int = 20000
    """At most this many training frames enter the PCA that initialises the decoder's last layer."""
    seed: int = 0
    replay_aux: bool = True
    """Fine-tuning presets: mix auxiliary (synthetic) clips into the subject's batches."""
    augment: AugmentConfig | None = None
    """Audio augmentation of the training clips (noise, reverb, band limits, codec, gain); None: clean."""
    frozen: tuple[str, ...] = ()
    """Parameter-name prefixes kept at their initial values (e.g. ``("audio_encoder",)`` fine-tunes the
    decomposition network only; names as in ``JointModel.named_parameters()``)."""
    pose_anchor: float = 0.0
    """Fine-tuning presets: the share of the fine-tune's shift of the mean pose that enroll takes back
    towards the base model's (0: none, 1: the base's mean pose with the fine-tune's motion); see
    ``psfa.pipeline.pose_anchor`` and docs/benchmarks/quality-enroll-anchor."""
    weight_share: float = 1.0
    """Fine-tuning presets: the share of the fine-tune's change of every weight that enroll keeps (1:
    the fine-tuned weights; 0.5: halfway back to the base model's), a weight-space blend of base and
    fine-tune in the manner of WiSE-FT (Wortsman et al., CVPR 2022); see ``psfa.training.blend`` and
    docs/benchmarks/quality-enroll-weight-share (0.75: a lower static ratio by a smaller motion)."""
    dropout: float | None = None
    """Fine-tuning presets: the drop probability of every dropout of the base network while fine-tuning
    (None: the network's own, 0.1); a regulariser against fitting the subject's few seconds by heart."""
    soup: int = 1
    """Fine-tuning presets: enroll fine-tunes this many copies of the base model, with seeds ``seed``,
    ``seed + 1``, ..., and keeps the mean of their weights, a "model soup" (Wortsman et al., ICML 2022):
    one network at inference, with less of one run's batch order and dropout in it; costs ``soup`` x the
    training time (``psfa.training.blend``). Measured in docs/benchmarks/quality-enroll-ensemble: it
    shrinks the motion (the fine-tunes leave the base in different directions), so ``fast`` keeps 1."""
    grad_clip: float | None = None
    """Clip the global gradient norm to this before every step (None: no clipping; every step records
    the norm it measured, ``grad_norm_median`` / ``grad_norm_max`` in the metrics). A schedule-study knob
    (docs/benchmarks/quality-enroll-ensemble); ``fast`` does not clip."""
    companion_lr: float | None = None
    """Fine-tuning presets: also fine-tune the companion base (``PSFA_COMPANION_MODEL_DIR``, default
    psfa/assets/base_phonectc) on the subject at this learning rate, with the rest of this preset, and
    animate with the mean of the two models' displacements (:mod:`psfa.inference.companion`); None: one
    model. The time cap ``max_seconds`` is shared by both fine-tunes."""
    corpus_repeats: tuple[int, ...] = ()
    """Windows of the i-th training corpus are visited this many times per epoch (default 1 each):
    fine-tuning puts the subject's corpus first and oversamples it; a base run oversamples real clips."""

    @property
    def history(self) -> int:
        return self.model.history

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> TrainConfig:
        d = dict(data)
        d["model"] = ModelConfig.from_dict(d["model"])
        d["losses"] = LossWeights(**d["losses"])
        d["motion"] = MotionLossConfig(**d["motion"])
        if d.get("augment") is not None:
            aug = dict(d["augment"])
            fields: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in aug.items()}
            d["augment"] = AugmentConfig(**fields)
        for key in ("corpus_repeats", "frozen"):  # JSON lists back to the tuples of the dataclass
            if key in d:
                d[key] = tuple(d[key])
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})


def _paper_model() -> ModelConfig:
    return ModelConfig()


#: The base model's audio features: log-mel (40) beside the speech embedding (96); see docs/method.md.
BASE_FEATURIZER = "logmel+speechemb"
BASE_FEATURE_DIM = 40 + 96


#: Motion loss weights of enrollment: lip x25 and the closure term x5 won the enroll-job loss study
#: (docs/benchmarks/quality-enroll-loss); frozen, so one instance is shared safely.
ENROLL_MOTION = MotionLossConfig(lip_weight=25.0, closure_weight=5.0)


def with_loss_weights(motion: MotionLossConfig, lip_weight: float | None = None,
                      closure_weight: float | None = None) -> MotionLossConfig | None:
    """``motion`` with the lip and closure weights given (the CLI's overrides); None when neither is."""
    changes = {k: v for k, v in (("lip_weight", lip_weight), ("closure_weight", closure_weight)) if v is not None}
    return replace(motion, **changes) if changes else None


def _base_model() -> ModelConfig:
    """The base / fast network: the paper's, with a 256-wide transformer feed-forward (3.5x faster)."""
    return ModelConfig(audio=AudioEncoderConfig(d_ff=256, feature_dim=BASE_FEATURE_DIM))


def _tiny_model() -> ModelConfig:
    return ModelConfig(
        audio=AudioEncoderConfig(d_model=16, heads=2, d_ff=32, encoder_layers=1, dropout=0.0),
        decomposition=DecompositionConfig(
            spiral=SpiralEncoderConfig(channels=(4, 8, 8)),
            decoder=DecoderConfig(code_dim=16, style_dim=8, channels=(16, 16, 16), hidden=(32, 32, 16),
                                  basis_size=8, dropout=0.0),
            content_dim=16, style_feature_dim=8, style_dim=8))


ABLATIONS = ("baseline", "naive-style-encoder", "style-embedding", "no-swap", "no-pq", "no-cycle", "no-two-pass")


def _without_style(model: ModelConfig) -> ModelConfig:
    dec = replace(model.decomposition.decoder, style_dim=0)
    return replace(model, decomposition=replace(model.decomposition, style_mode="none", decoder=dec))


def apply_ablation(config: TrainConfig, ablation: str) -> TrainConfig:
    """The paper's ablations as switches on any preset (the ablation table of docs/method.md).

    ``no-cycle`` drops L_cyc of the decomposition network (the audio path's cycle term, which reuses
    the pass-2 style codes, stays); ``no-two-pass`` drops pass 2 entirely (no L_cyc, no L_cyc^A).
    """
    w = config.losses
    name = f"{config.name}+{ablation}" if config.name != "paper" else ablation
    if ablation == "baseline":
        return replace(config, name=name, model=_without_style(config.model), subject_only=True, two_pass=False,
                       losses=replace(w, swp=0.0, cyc=0.0, swp_audio=0.0, cyc_audio=0.0))
    if ablation == "naive-style-encoder":
        return replace(config, name=name, two_pass=False,
                       losses=replace(w, swp=0.0, cyc=0.0, swp_audio=0.0, cyc_audio=0.0))
    if ablation == "style-embedding":
        dec = replace(config.model.decomposition, style_mode="embedding")
        return replace(config, name=name, model=replace(config.model, decomposition=dec))
    if ablation == "no-swap":
        return replace(config, name=name, losses=replace(w, swp=0.0, swp_audio=0.0))
    if ablation == "no-pq":
        return replace(config, name=name, use_pq=False)
    if ablation == "no-cycle":
        return replace(config, name=name, losses=replace(w, cyc=0.0))
    if ablation == "no-two-pass":
        return replace(config, name=name, two_pass=False, losses=replace(w, cyc=0.0, cyc_audio=0.0))
    raise UserError(f"unknown ablation {ablation!r}; one of {', '.join(ABLATIONS)}")


def _presets() -> dict[str, TrainConfig]:
    paper = TrainConfig(name="paper", model=_paper_model())
    out = {
        "paper": paper,
        "base": TrainConfig(name="base", model=_base_model(), featurizer=BASE_FEATURIZER, epochs=6, lr=3e-4,
                            decay_after=4, batch_pairs=8, augment=AugmentConfig()),
        # the subject's corpus comes first in enroll and is visited 3x as often as the replayed clips; the
        # step budget is the plan and the time cap only a safety net (docs/method.md, "Enrollment budget");
        # lip x25 and the closure term x5 won the enroll-job loss study (docs/benchmarks/quality-enroll-loss);
        # 100 steps scored as well as 300 on other sessions, at a third of the time (quality-enroll-steps);
        # half the fine-tune's mean-pose shift taken back: 0.879 -> 0.80 static ratio (quality-enroll-anchor);
        # lr 8e-4, not 2e-4: 0.800 -> 0.763 static ratio, false closures 0.12 -> 0.09 (quality-enroll-lr);
        # the phone-recogniser base fine-tuned beside it at 3e-4 and the two averaged: static ratio
        # 0.741-0.756, gap correlation 0.64-0.66, closure recall 0.81-0.86 (quality-enroll-ensemble)
        "fast": TrainConfig(name="fast", model=_base_model(), init="base", epochs=1000, lr=8e-4, decay_after=1000,
                            batch_pairs=8, max_steps=100, max_seconds=900.0, corpus_repeats=(3,),
                            motion=ENROLL_MOTION, pose_anchor=0.5, companion_lr=3e-4),
        "tiny": TrainConfig(name="tiny", model=_tiny_model(), epochs=1, lr=1e-3, batch_pairs=2, max_steps=6,
                            pca_frames=2000, replay_aux=False),
    }
    for ab in ABLATIONS:
        out[ab] = apply_ablation(paper, ab)
    return out


def preset_names() -> list[str]:
    return list(_presets())


def get_preset(name: str, **overrides) -> TrainConfig:
    """A preset by name, with optional field overrides (e.g. ``epochs=2``)."""
    presets = _presets()
    if name not in presets:
        raise UserError(f"unknown preset {name!r}; available: {', '.join(presets)}")
    return replace(presets[name], **overrides) if overrides else presets[name]
