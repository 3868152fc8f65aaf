"""Animation with the model loaded once per worker process.

``psfa.inference.pipeline.animate`` loads its checkpoint on every call (~0.3 s even for the tiny
network here). This does the same steps with the loaded checkpoint kept in the process's LRU
(:meth:`worker.context.WorkerContext.cached_model`). ``tests/worker/test_worker_integration.py``
checks that the result equals ``pipeline.animate`` exactly, so the two cannot drift apart silently.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from psfa.errors import InputMediaError, UserError
from worker.context import WorkerContext


def load(ctx: WorkerContext, checkpoint_dir: Path):
    from psfa.training.checkpoint import load_checkpoint

    return ctx.cached_model(str(Path(checkpoint_dir).resolve()), lambda: load_checkpoint(checkpoint_dir))


def animate(ctx: WorkerContext, audio: np.ndarray, checkpoint_dir: Path, style_code, progress=None):
    """Speech ``(S,)`` 16 kHz -> Animation at 25 fps (as ``pipeline.animate``)."""
    from psfa.audio.features import get_featurizer
    from psfa.export.animation import Animation
    from psfa.inference.generate import audio_to_windows, generate

    report = progress or (lambda stage, fraction: None)
    report("animate", 0.0)
    audio = np.asarray(audio, np.float32).reshape(-1)
    if audio.size < 16000 // 25:
        raise InputMediaError("the audio is shorter than one video frame (40 ms)", code="too-short")
    ck = load(ctx, checkpoint_dir)
    feat = ctx.cached_model(f"featurizer:{ck.featurizer}", lambda: get_featurizer(ck.featurizer))
    windows, _ = audio_to_windows(audio, feat)
    report("animate", 0.2)
    style = None
    if ck.model.decomposition.has_style:
        style = np.asarray(style_code, np.float32).reshape(-1)
        want = ck.model.config.decomposition.style_dim
        if style.size != want:
            raise UserError(f"style code has {style.size} values; the checkpoint needs {want}", code="style-mismatch")
    disp = generate(ck.model, windows, style, feat.silence)
    identity = ck.identity if ck.identity is not None else ck.topology.template
    anim = Animation(displacements=disp.astype(np.float32), identity=np.asarray(identity, np.float32),
                     triangles=ck.topology.triangles, fps=25.0, topology=ck.topology.name, audio=audio,
                     sample_rate=16000)
    report("animate", 1.0)
    return anim
