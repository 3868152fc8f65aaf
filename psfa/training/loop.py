"""Joint training: build or fine-tune the model, run two-pass swap steps, write the checkpoint."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from psfa.audio.features import get_featurizer
from psfa.data.corpus import Corpus
from psfa.data.sampler import PairSampler
from psfa.errors import UserError
from psfa.inference.offset import model_lag_ms
from psfa.inference.style import subject_styles
from psfa.models.dropout import set_dropout
from psfa.models.joint import JointModel, build_model
from psfa.progress import Progress
from psfa.topology import Topology, get_topology
from psfa.training.basis import collect_frames, pca_basis
from psfa.training.card import write_model_card
from psfa.training.checkpoint import check_topology, load_checkpoint, load_optimizer_state, read_meta, save_checkpoint
from psfa.training.device import resolve_device, torch_threads
from psfa.training.presets import TrainConfig
from psfa.training.step import train_step

log = logging.getLogger(__name__)


@dataclass
class TrainResult:
    checkpoint_dir: Path
    metrics: dict
    seconds: float
    steps: int
    windows_per_second: float
    planned_steps: int = 0
    """Steps the schedule asked for (epochs x batches, capped by ``max_steps``)."""
    stopped_by: str = "schedule"
    """``schedule`` (all planned steps ran) or ``time`` (``max_seconds`` cut the run short)."""

    @property
    def budget_met(self) -> bool:
        return self.steps >= self.planned_steps


def lr_factor(config: TrainConfig, epoch: int) -> float:
    """Paper schedule: 1 up to ``decay_after``, then ``decay`` per epoch, floored at ``lr_floor``."""
    return max(config.lr_floor, config.decay ** max(0, epoch - config.decay_after))


def anneal_factor(config: TrainConfig, step: int, total_steps: int) -> float:
    """Linear from 1 at step 0 to ``config.anneal_to`` at the last of ``total_steps`` planned steps."""
    if config.anneal_to == 1.0 or total_steps <= 1:
        return 1.0
    return 1.0 - (1.0 - config.anneal_to) * min(step, total_steps - 1) / (total_steps - 1)


def seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % (2 ** 32))


def _batch_to(batch, device: torch.device):
    if device.type == "cpu":
        return batch
    fields = {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in vars(batch).items()}
    return type(batch)(**fields)


def _open_topology(corpora: list[Corpus]) -> Topology:
    names = {c.topology for c in corpora}
    if len(names) != 1:
        raise UserError(f"corpora mix topologies {sorted(names)}; train on one topology at a time")
    return get_topology(names.pop())


def make_sampler(corpora: list[Corpus], featurizer, config: TrainConfig, subjects: list[str] | None):
    return PairSampler(corpora, featurizer, batch_pairs=config.batch_pairs, window=config.window,
                       history=config.history, hop=config.hop, width=config.model.audio.window,
                       seed=config.seed, subjects=subjects, augment=config.augment, repeats=config.corpus_repeats,
                       closure_level=config.motion.closure_level if config.motion.closure_weight else None)


def initial_model(config: TrainConfig, corpora: list[Corpus], topology: Topology, num_subjects: int,
                  subjects: list[str] | None, init: Path | None) -> tuple[JointModel, TrainConfig]:
    """Fresh model with the PCA-initialised last layer, or the weights of ``init`` (fine-tuning)."""
    if init is not None:
        ck = load_checkpoint(init)
        ck.check_topology(topology.name, topology.num_vertices)
        if ck.train_config.featurizer != config.featurizer:
            config = replace(config, featurizer=ck.train_config.featurizer)
        if ck.model.config != config.model:
            log.info("fine-tuning keeps the base network's architecture (%s)", ck.train_config.name)
            config = replace(config, model=ck.model.config)
        if config.dropout is not None:
            set_dropout(ck.model, config.dropout)
        return ck.model, config
    mc = config.model
    if mc.decomposition.style_mode == "embedding":
        mc = replace(mc, decomposition=replace(mc.decomposition, num_subjects=num_subjects))
        config = replace(config, model=mc)
    model = build_model(mc, topology.template, topology.triangles)
    frames = collect_frames(corpora, config.pca_frames, config.seed, subjects)
    comps, rms = pca_basis(frames, mc.decomposition.decoder.basis_size, config.seed)
    model.decomposition.decoder.set_basis(torch.from_numpy(comps))
    model.decomposition.motion_scale.fill_(rms)
    return model, config


def train(config: TrainConfig, corpora: list[Corpus], out_dir: Path | str, *, init: Path | str | None = None,
          subjects: list[str] | None = None, progress: Progress | None = None, resume: bool = False,
          device: str = "auto", identity: np.ndarray | None = None, extra_meta: dict | None = None,
          threads: int | None = None) -> TrainResult:
    """Train (or fine-tune from ``init``) and write a checkpoint folder at ``out_dir``.

    Args:
        config: a preset (``get_preset``) possibly with overrides.
        corpora: training corpora (one topology).
        init: base checkpoint to fine-tune (required when ``config.init == "base"``).
        subjects: restrict training to these subjects (``baseline`` trains on one subject).
        progress: ``progress(stage, fraction)``; stages ``prepare``, ``train``, ``save``.
        resume: continue from the optimiser state saved in ``out_dir``.
        threads: torch intra-op threads for this call (``None``: unchanged; see ``torch_threads``).
    Returns:
        a :class:`TrainResult`; the resolved config is ``out_dir/config.json``.
    """
    with torch_threads(threads):
        return _train(config, corpora, Path(out_dir), init, subjects, progress, resume, device, identity, extra_meta)


def _train(config, corpora, out_dir, init, subjects, progress, resume, device, identity, extra_meta) -> TrainResult:
    report = progress or (lambda stage, fraction: None)
    report("prepare", 0.0)
    seed_everything(config.seed)
    dev = resolve_device(device)
    topology = _open_topology(corpora)
    if config.init == "base" and init is None:
        raise UserError(f"preset {config.name!r} fine-tunes a base model; pass one (--init / base_model)")
    resume_state: dict = {}
    if resume and (out_dir / "train_state.json").is_file():
        check_topology(read_meta(out_dir), topology.name, topology.num_vertices, out_dir)
        ck = load_checkpoint(out_dir)
        # the saved run's settings, with the new call's limits (so a run can be extended)
        model = ck.model
        config = replace(ck.train_config, epochs=config.epochs, max_steps=config.max_steps,
                         max_seconds=config.max_seconds)
        log.info("resuming %s", out_dir)
    else:
        resume = False
    if init is not None and not resume:  # fine-tuning keeps the base's audio features (and their size)
        base_featurizer = read_meta(init).get("featurizer")
        if base_featurizer and base_featurizer != config.featurizer:
            log.info("fine-tuning uses the base model's featurizer %s", base_featurizer)
            config = replace(config, featurizer=base_featurizer)
    featurizer = get_featurizer(config.featurizer)
    if config.model.audio.feature_dim != featurizer.dim and init is None and not resume:
        config = replace(config, model=replace(config.model, audio=replace(config.model.audio, feature_dim=featurizer.dim)))
    sampler = make_sampler(corpora, featurizer, config, subjects)
    if not resume:
        model, config = initial_model(config, corpora, topology, len(sampler.subjects), subjects,
                                      Path(init) if init is not None else None)
    sampler.width = model.config.audio.window  # a fine-tune (or resumed run) keeps its network's window
    if model.config.audio.feature_dim != featurizer.dim:
        raise UserError(f"model expects {model.config.audio.feature_dim}-d audio features, featurizer "
                        f"{featurizer.name!r} gives {featurizer.dim}")
    model.to(dev).train()
    optimizer = torch.optim.Adam(_trainable(model, config.frozen), lr=config.lr)
    start_epoch, step = 0, 0
    if resume:
        resume_state = load_optimizer_state(out_dir, optimizer)
        start_epoch, step = int(resume_state.get("epoch", 0)), int(resume_state.get("step", 0))
    lip_pairs = torch.as_tensor(topology.lip_pairs, device=dev)
    per_epoch = max(1, len(sampler))
    total_steps = config.epochs * per_epoch
    if config.max_steps is not None:
        total_steps = min(total_steps, config.max_steps)
    report("prepare", 1.0)
    t0 = time.perf_counter()
    train_seconds = 0.0
    windows = 0
    history: list[dict[str, float]] = []
    stop = step >= total_steps
    stopped_by = "schedule"
    epoch = start_epoch
    while not stop and epoch < config.epochs:
        epoch_lr = config.lr * lr_factor(config, epoch)
        for batch in sampler:
            for group in optimizer.param_groups:
                group["lr"] = epoch_lr * anneal_factor(config, step, total_steps)
            tic = time.perf_counter()
            parts = train_step(model, _batch_to(batch, dev), config, optimizer, lip_pairs)
            train_seconds += time.perf_counter() - tic
            windows += 2 * int(batch.motion_i.shape[0])
            history.append(parts)
            step += 1
            report("train", min(1.0, step / total_steps))
            if step % 25 == 0:
                log.info("epoch %d step %d/%d loss %.4f", epoch, step, total_steps, parts["total"])
            if step >= total_steps:
                stop = True
                break
            if config.max_seconds is not None and time.perf_counter() - t0 > config.max_seconds:
                stopped_by, stop = "time", True
                log.warning("training stopped by its %.0f s time cap after %d of %d planned steps",
                            config.max_seconds, step, total_steps)
                break
        epoch += 1
        if not stop and epoch < config.epochs:
            _save(out_dir, model, config, topology, corpora, sampler, history, identity, extra_meta, optimizer,
                  {"epoch": epoch, "step": step})
    report("save", 0.0)
    metrics = _save(out_dir, model, config, topology, corpora, sampler, history, identity, extra_meta, optimizer,
                    {"epoch": epoch, "step": step, "done": True})
    seconds = time.perf_counter() - t0
    report("save", 1.0)
    return TrainResult(out_dir, metrics, seconds, step, windows / max(train_seconds, 1e-9), total_steps, stopped_by)


def corpus_sources(corpora: list[Corpus]) -> list[dict]:
    """What each training corpus was made of, for the model card: ``sources.json`` rows (videos with
    their licence, written by ``psfa corpus aux``) or the generator recorded in ``meta.json``."""
    out = []
    for c in corpora:
        entry: dict = {"corpus": c.root.name, "clips": len(c), "minutes": round(c.minutes, 3)}
        for name, key in (("sources.json", "videos"), ("meta.json", "generator")):
            path = c.root / name
            if path.is_file():
                try:
                    entry[key] = json.loads(path.read_text())
                except (OSError, ValueError):
                    pass
        out.append(entry)
    return out


def _trainable(model: torch.nn.Module, frozen: tuple[str, ...]) -> list[torch.nn.Parameter]:
    """The parameters to optimise: all but those whose name starts with one of ``frozen`` (these get
    ``requires_grad = False``). Raises if a prefix names no parameter or nothing is left to train."""
    named = list(model.named_parameters())
    unknown = [p for p in frozen if not any(n.startswith(p) for n, _ in named)]
    if unknown:
        raise UserError(f"frozen names no parameter: {', '.join(unknown)} (prefixes of the model's parameter names, "
                        "e.g. audio_encoder, decomposition.decoder)")
    out = []
    for name, param in named:
        keep = any(name.startswith(p) for p in frozen)
        param.requires_grad_(not keep)
        if not keep:
            out.append(param)
    if not out:
        raise UserError("frozen leaves no parameter to train")
    if frozen:
        log.info("training %d of %d parameter tensors (frozen: %s)", len(out), len(named), ", ".join(frozen))
    return out


def _summary(history: list[dict[str, float]]) -> dict:
    if not history:
        return {}
    tail = history[-max(1, min(len(history), 20)):]
    keys = sorted({k for h in tail for k in h} - {"grad_norm"})
    norms = [h["grad_norm"] for h in history if "grad_norm" in h]
    grad = {"grad_norm_median": float(np.median(norms)), "grad_norm_max": float(max(norms))} if norms else {}
    return {"first_loss": history[0].get("total"), "steps": len(history), **grad,
            **{f"loss_{k}": float(np.mean([h[k] for h in tail if k in h])) for k in keys}}


def _save(out_dir, model, config, topology, corpora, sampler, history, identity, extra_meta, optimizer, state) -> dict:
    metrics = _summary(history)
    meta = {
        "preset": config.name,
        "sources": corpus_sources(corpora),
        "featurizer": config.featurizer,
        "corpus": {"paths": [str(c.root) for c in corpora], "subjects": list(sampler.subjects),
                   "minutes": round(sum(c.minutes for c in corpora), 3)},
        "metrics": metrics,
        "styles": subject_styles(model, corpora, list(sampler.subjects)) if model.decomposition.has_style else {},
        "train_state": state,
    }
    if state.get("done") and config.init == "scratch" and model.decomposition.has_style:
        meta["av_lag"] = model_lag_ms(model.eval(), sampler.featurizer, meta["styles"], corpora, topology)
        meta["av_lag_ms"] = meta["av_lag"]["av_lag_ms"]
    meta.update(extra_meta or {})
    save_checkpoint(out_dir, model, config, topology, meta=meta, identity=identity, optimizer=optimizer,
                    train_state=state)
    write_model_card(out_dir, read_meta(out_dir))
    model.train()
    return metrics
