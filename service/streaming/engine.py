"""The per-process side of streaming: models and featurizers cached once per process, a bounded thread
pool for featurization and inference (off the event loop), and the count of open streams.

Models are cached in a :class:`worker.context.WorkerContext` -- the fast path's one when the API runs
it (service/fast_animate.py), so a checkpoint is loaded once for both -- with
:func:`worker.inference.load`, the worker's own loader. One engine per app, on ``app.state``.
"""

from __future__ import annotations

import concurrent.futures
import threading
from dataclasses import dataclass
from typing import Any

import numpy as np

from psfa.errors import UserError
from service.streaming.config import StreamConfig


@dataclass(frozen=True)
class Loaded:
    """What a stream of one style version needs (shared by its streams; read-only)."""

    checkpoint: Any
    featurizer: Any
    parts: list
    style: np.ndarray | None
    style_models: int = 1
    """Models the style version animates with in a job: 2 with a companion (:mod:`psfa.inference.companion`),
    whose phone recogniser cannot stream, so a stream runs the first model alone."""


class StreamEngine:
    def __init__(self, ctx, config: StreamConfig) -> None:
        self.ctx = ctx
        self.config = config
        self.pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, config.threads),
                                                          thread_name_prefix="psfa-stream")
        self._lock = threading.Lock()
        self.open = 0
        self.served = 0

    def acquire(self) -> bool:
        """Count one more open stream; False when ``max_sessions`` are open."""
        with self._lock:
            if self.open >= self.config.max_sessions:
                return False
            self.open += 1
            return True

    def release(self) -> None:
        with self._lock:
            self.open -= 1
            self.served += 1

    def load(self, style_version) -> Loaded:
        """The checkpoint, featurizer (and its streaming parts) and style code of a style version, from
        the process's cache (blocking: call it in the pool)."""
        from psfa.inference.companion import companion_dir
        from service.streaming.features import stream_parts
        from worker import inference as cached

        self.ctx.warm.wait()  # a warm-up in progress loads these models
        folder = self.ctx.checkpoint_dir(style_version.id, style_version.checkpoint_key)
        ck = cached.load(self.ctx, folder)
        feat = cached.featurizer(self.ctx, ck.featurizer)
        parts = self.ctx.cached_model(f"stream-parts:{ck.featurizer}", lambda: stream_parts(ck.featurizer))
        style = None
        if ck.model.decomposition.has_style:
            style = np.asarray(style_version.code, np.float32).reshape(-1)
            want = ck.model.config.decomposition.style_dim
            if style.size != want:
                raise UserError(f"style code has {style.size} values; the checkpoint needs {want}",
                                code="style-mismatch")
        return Loaded(ck, feat, parts, style, 1 if companion_dir(folder) is None else 2)

    def arkit_solver(self, style_version, loaded: Loaded):
        """The ARKit solver of a style version's identity mesh, built once per process (blocking: call
        it in the pool)."""
        from psfa.export.arkit import solver_for

        ck = loaded.checkpoint
        identity = ck.identity if ck.identity is not None else ck.topology.template
        return self.ctx.cached_model(f"arkit-solver:{style_version.id}",
                                     lambda: solver_for(ck.topology.name, identity))

    def step(self, session):
        """``session.step()`` with the service's torch thread setting (call it in the pool)."""
        from worker.inference import inference_threads

        with inference_threads(self.ctx):
            return session.step()

    def status(self) -> dict:
        return {"open": self.open, "max_sessions": self.config.max_sessions, "served": self.served,
                "threads": self.config.threads}

    def stop(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


def get_engine(app) -> StreamEngine:
    """The app's engine, created on first use (on the event loop, in the serving process after any fork;
    ``app.state.stream_config`` overrides the defaults)."""
    engine = getattr(app.state, "stream_engine", None)
    if engine is None:
        engine = StreamEngine(_context(app), getattr(app.state, "stream_config", None) or StreamConfig())
        app.state.stream_engine = engine
    return engine


def _context(app):
    fast = getattr(app.state, "fast_animate", None)
    if fast is not None:
        return fast.ctx
    from worker.context import WorkerContext

    return WorkerContext(app.state.settings, app.state.registry, app.state.storage)
