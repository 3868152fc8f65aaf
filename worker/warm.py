"""Warm processes: the models an animation needs, loaded when a process starts, not by its first request.

:func:`warm_up` loads, into the process's bounded cache (:meth:`WorkerContext.cached_model`,
``PSFA_MODEL_CACHE_SIZE`` entries), the checkpoints of the ``PSFA_WARM_STYLES`` most recently made
current style versions, with their companions (:mod:`psfa.inference.companion`), and their featurizers
(the shipped base's ``logmel+speechemb``: its ONNX sessions and silence features; the companion base's
``logmel+phonectc``: the phone recogniser) -- both bases' featurizers even when no subject exists yet --
and runs one short animation through each style, so torch's kernels and buffers exist before a request
comes.

Celery pool processes start it in a thread after the fork (:func:`install`); the API process does the
same for its fast path (service/fast_animate.py). A request that comes meanwhile waits for the warm-up
(:meth:`WarmState.wait`) instead of loading the same models a second time. Each pool process records
``{"warm", "models", "seconds"}`` under its pid in its worker's heartbeat row (``workers.state``), so
``GET /v1/health`` tells warm from cold workers.
"""

from __future__ import annotations

import logging
import os
import shutil
import threading
import time
from typing import Any

import numpy as np
from sqlalchemy import select

from service.registry.models import StyleVersion, Subject, WorkerHeartbeat
from worker.context import WorkerContext

log = logging.getLogger(__name__)

#: seconds of quiet noise animated once per loaded model: a typical short request's shapes, so torch's
#: and onnxruntime's buffers and the decoders exist before the first request
_PRIME_SECONDS = 10.0


def current_styles(ctx: WorkerContext, limit: int) -> list[StyleVersion]:
    """The current style versions of subjects, most recently created first."""
    if limit <= 0:
        return []
    with ctx.registry.session() as s:
        return list(s.scalars(select(StyleVersion).join(Subject, Subject.current_style_version_id == StyleVersion.id)
                              .order_by(StyleVersion.created_at.desc()).limit(limit)))


def warm_up(ctx: WorkerContext) -> dict[str, Any]:
    """Load the base featurizer and the current styles' models (see the module docstring); returns
    ``{"warm": True, "models": [...], "seconds": s}`` (``warm`` False with ``error`` when loading failed)."""
    from psfa.inference.companion import COMPANION
    from psfa.pipeline import animate_loaded, default_base_model, default_companion_model
    from psfa.training.checkpoint import read_meta
    from worker import inference as cached

    t0 = time.perf_counter()
    loaded: list[str] = []
    try:
        for base in (default_base_model(), default_companion_model()):
            name = read_meta(base).get("featurizer") or "" if (base / "meta.json").is_file() else ""
            if name:
                cached.featurizer(ctx, name)
                loaded.append(f"featurizer:{name}")
        audio = _prime_audio(ctx)
        for style in current_styles(ctx, ctx.settings.warm_styles):
            folder = ctx.checkpoint_dir(style.id, style.checkpoint_key)
            ck = cached.load(ctx, folder)
            companion = cached.load_companion(ctx, folder)
            loaded.append(style.id if companion is None else f"{style.id}+{COMPANION}")
            with cached.inference_threads(ctx):
                anim = animate_loaded(audio, ck, cached.featurizer(ctx, ck.featurizer), style.code,
                                      precision=ctx.settings.inference_precision, companion=companion)
            if not (_prime_dir(ctx) / "prime.npz").exists():  # the exporter's first write
                anim.save_npz(_prime_dir(ctx) / "prime.npz")
    except Exception as e:  # a cold process still works; it loads on the first request
        log.warning("warm-up failed after %s: %s", loaded, e, exc_info=True)
        return {"warm": False, "models": loaded, "seconds": round(time.perf_counter() - t0, 2),
                "error": f"{type(e).__name__}: {str(e)[:200]}"}
    finally:
        shutil.rmtree(_prime_dir(ctx), ignore_errors=True)
    seconds = round(time.perf_counter() - t0, 2)
    log.info("warm in %.2f s: %s", seconds, ", ".join(loaded) or "nothing to load")
    return {"warm": True, "models": loaded, "seconds": seconds}


def _prime_dir(ctx: WorkerContext):
    return ctx.work_root / f"warm-up-{os.getpid()}"


def _prime_audio(ctx: WorkerContext) -> np.ndarray:
    """Quiet noise as a WAV file, checked and decoded as an upload is (imports and opens the decoders)."""
    import wave

    from psfa.audio.decode import load_audio
    from service.media import check_audio

    noise = (np.random.default_rng(0).standard_normal(int(16000 * _PRIME_SECONDS)) * 0.01).astype(np.float32)
    folder = _prime_dir(ctx)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "prime.wav"
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(16000)
        w.writeframes((noise * 32767).astype("<i2").tobytes())
    check_audio(path, max_s=3600)
    return load_audio(path)


def start(ctx: WorkerContext, node: str | None = None) -> threading.Thread | None:
    """Warm ``ctx`` in a daemon thread (once per context); with ``node``, record the outcome in that
    worker's heartbeat row. None when warming is off or already started."""
    if not ctx.settings.warm_models or not ctx.warm.begin():
        return None

    def run() -> None:
        info = warm_up(ctx)
        ctx.warm.finish(info)
        if node:
            report(ctx, node, info)

    thread = threading.Thread(target=run, name="psfa-warm-up", daemon=True)
    thread.start()
    return thread


def report(ctx: WorkerContext, node: str, info: dict[str, Any], tries: int = 30) -> bool:
    """Write ``info`` under this pid in ``node``'s heartbeat row; retried while the row does not exist
    yet (the first heartbeat may come after a fast warm-up)."""
    pid = str(os.getpid())
    for _ in range(tries):
        try:
            with ctx.registry.session() as s:
                row = s.get(WorkerHeartbeat, node)
                if row is not None:
                    row.state = {**(row.state or {}), pid: info}
                    return True
        except Exception:  # cosmetic; try again
            log.debug("could not record the warm state", exc_info=True)
        time.sleep(1.0)
    return False


def prune(state: dict | None, pids: set[int] | None) -> dict | None:
    """``state`` without the entries of pool processes that are gone (``pids``: the live ones; None:
    unknown, nothing pruned)."""
    if not state or pids is None:
        return state
    return {k: v for k, v in state.items() if k.isdigit() and int(k) in pids}


def summary(state: dict | None) -> str:
    """``warm`` when every recorded pool process is warm, ``warming`` when none recorded yet, else
    ``cold``."""
    if not state:
        return "warming"
    return "warm" if all(v.get("warm") for v in state.values()) else "cold"


def install(app) -> None:
    """Warm every pool process of ``app``'s worker after the fork (Celery's ``worker_process_init``);
    the node name is taken in the parent at ``celeryd_init``."""
    from celery.signals import celeryd_init, worker_process_init

    def _node(sender=None, **_kw) -> None:
        app.__dict__["_psfa_node"] = sender  # celeryd_init: sender is the node name (psfa-embedded@host)

    def _warm(**_kw) -> None:
        from worker.context import get_context

        start(get_context(app), app.__dict__.get("_psfa_node"))

    celeryd_init.connect(_node, weak=False, dispatch_uid=f"psfa-node-{id(app)}")
    worker_process_init.connect(_warm, weak=False, dispatch_uid=f"psfa-warm-{id(app)}")
