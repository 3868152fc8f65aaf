"""Per-process worker resources: registry, storage, and caches (checkpoints, loaded models).

Created lazily in each worker process (after the prefork fork, so no connection is shared between
processes) and kept on the Celery app instance, keyed by pid.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from celery import Celery

from psfa.settings import Settings
from service.registry.db import Registry
from service.storage import Storage, open_storage


class WarmState:
    """The warm-up of one process: ``begin`` when it starts, ``finish`` with what it loaded; a request
    that needs the models ``wait`` s for it (at most ``timeout_s``) instead of loading them twice."""

    def __init__(self) -> None:
        self._done = threading.Event()
        self._lock = threading.Lock()
        self.started = False
        self.info: dict[str, Any] = {"warm": False}

    def begin(self) -> bool:
        """True the first time (the caller warms up), False when a warm-up already started."""
        with self._lock:
            if self.started:
                return False
            self.started = True
            return True

    def finish(self, info: dict[str, Any]) -> None:
        self.info = info
        self._done.set()

    @property
    def ready(self) -> bool:
        return self._done.is_set() and bool(self.info.get("warm"))

    def wait(self, timeout_s: float = 300.0) -> None:
        """Block while a started warm-up runs (returns at once when none was started)."""
        if self.started:
            self._done.wait(timeout_s)


@dataclass
class WorkerContext:
    settings: Settings
    registry: Registry
    storage: Storage
    checkpoints: dict[str, Path] = field(default_factory=dict)
    models: OrderedDict[str, Any] = field(default_factory=OrderedDict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    warm: WarmState = field(default_factory=lambda: WarmState())
    """Whether the models were loaded at start (worker/warm.py)."""
    aligner: Any = None
    """What aligns transcripts for the lip closures: None, pocketsphinx in this process; the API's fast
    path sets a :class:`psfa.audio.alignment.AlignerProcess` (pocketsphinx holds the GIL while it
    decodes, which would stall every request the API serves meanwhile)."""

    @property
    def work_root(self) -> Path:
        return self.settings.data_dir / "work"

    def checkpoint_dir(self, style_version_id: str, key: str) -> Path:
        """A local copy of a style version's checkpoint folder, fetched once per process."""
        with self.lock:
            if style_version_id not in self.checkpoints:
                target = self.settings.data_dir / "cache" / "checkpoints" / style_version_id
                self.checkpoints[style_version_id] = self.storage.fetch_dir(key, target)
            return self.checkpoints[style_version_id]

    def cached_model(self, key: str, load, capacity: int | None = None) -> Any:
        """``load()`` once per process per key (LRU of ``capacity`` models, default
        ``settings.model_cache_size``)."""
        capacity = capacity or self.settings.model_cache_size
        with self.lock:
            if key in self.models:
                self.models.move_to_end(key)
                return self.models[key]
        model = load()
        with self.lock:
            self.models[key] = model
            while len(self.models) > capacity:
                self.models.popitem(last=False)
        return model


def get_context(app: Celery) -> WorkerContext:
    contexts: dict[int, WorkerContext] = app.__dict__.setdefault("_psfa_contexts", {})
    pid = os.getpid()
    if pid not in contexts:
        settings: Settings = app.psfa_settings
        contexts.clear()  # a forked child drops its parent's (shared-connection) context
        contexts[pid] = WorkerContext(settings, Registry(settings.resolved_database_url),
                                      open_storage(settings.resolved_storage_url))
    return contexts[pid]
