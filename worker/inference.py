"""Animation with the models loaded once per worker process.

``psfa.pipeline.animate`` loads its checkpoint on every call (~0.3 s even for the tiny
network here); the worker keeps the loaded checkpoint, its companion (:mod:`psfa.inference.companion`)
and their featurizers in the process's LRU (:meth:`worker.context.WorkerContext.cached_model`) and calls
``pipeline.animate_loaded`` with them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from worker.context import WorkerContext


def load(ctx: WorkerContext, checkpoint_dir: Path):
    from psfa.training.checkpoint import load_checkpoint

    return ctx.cached_model(str(Path(checkpoint_dir).resolve()), lambda: load_checkpoint(checkpoint_dir))


def featurizer(ctx: WorkerContext, name: str):
    from psfa.audio.features import get_featurizer

    return ctx.cached_model(f"featurizer:{name}", lambda: get_featurizer(name))


def load_companion(ctx: WorkerContext, checkpoint_dir: Path):
    """The companion of an enrolled checkpoint folder, cached; None when it was enrolled without one."""
    from psfa.inference.companion import companion_dir, companion_of

    folder = companion_dir(checkpoint_dir)
    if folder is None:
        return None
    ck = load(ctx, folder)
    return companion_of(ck, featurizer(ctx, ck.featurizer))


def animate(ctx: WorkerContext, audio: np.ndarray, checkpoint_dir: Path, style_code, progress=None,
            transcript: str | None = None, recognise: bool = False, models: str = "all"):
    """Speech ``(S,)`` 16 kHz -> Animation at 25 fps (as ``pipeline.animate``, with cached models; with a
    ``transcript``, closed lips on its /p b m/; ``models`` ``first``: without the companion)."""
    from psfa.inference.companion import for_style
    from psfa.pipeline import animate_loaded

    ctx.warm.wait()  # a warm-up in progress loads these models: wait for it rather than load them twice
    ck = load(ctx, checkpoint_dir)
    with inference_threads(ctx):
        return animate_loaded(audio, ck, featurizer(ctx, ck.featurizer), style_code, progress, transcript=transcript,
                              precision=ctx.settings.inference_precision, recognise=recognise, aligner=ctx.aligner,
                              companion=for_style(load_companion(ctx, checkpoint_dir), ck, style_code, models))


def inference_threads(ctx: WorkerContext):
    """torch's threads for one animation (``PSFA_INFERENCE_THREADS``; 0: unchanged)."""
    from psfa.training.device import torch_threads

    return torch_threads(ctx.settings.inference_threads or None)
