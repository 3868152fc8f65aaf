"""The fast path of short animations: run the animate job in the API process, not through the queue.

A short animation (audio up to ``PSFA_FAST_ANIMATE_MAX_S``, outputs among
``PSFA_FAST_ANIMATE_OUTPUTS``) is created exactly as any other: the same validation, limits,
idempotency record, tenant checks and queued job row in one transaction. Then, instead of publishing
its message, the API claims the job itself (``worker`` ``api@<host>:<pid>``, with a lease it renews) and
runs the worker's own code (:func:`worker.tasks.run_claimed` with :func:`worker.animate.run_animate`)
in a bounded executor of ``PSFA_FAST_ANIMATE_SLOTS`` threads, on models this process loaded at start
(worker/warm.py). That skips the broker round trip (the filesystem broker polls every 0.2 s), the
pool's hand-off and the client's wait loop; the job's record, logs, progress, artifacts, webhook and
envelope are what a worker would have written.

Under load it steps aside: when every slot is busy, when the models are not warm yet, or when the claim
is refused, the job is published to the queue as usual. If the API process dies while it runs one, the
lease expires and a worker's heartbeat requeues the job, as for a worker that died.
"""

from __future__ import annotations

import concurrent.futures
import logging
import os
import socket
import threading
from typing import Any

from psfa.audio.alignment import AlignerProcess
from psfa.settings import Settings
from service.registry import jobs as jobstate
from service.registry.db import Registry
from service.registry.models import Job
from service.storage import Storage

log = logging.getLogger(__name__)

#: characters of text per second of speech, to bound a text animation's length before synthesis
_CHARS_PER_SECOND = 15.0


class FastAnimator:
    """Runs short animate jobs in this process (see the module docstring). Create it in the process
    that serves (after any fork), :meth:`start` it, :meth:`stop` it at shutdown."""

    def __init__(self, settings: Settings, registry: Registry, storage: Storage, celery) -> None:
        from worker.context import WorkerContext

        self.settings = settings
        self.celery = celery
        self.ctx = WorkerContext(settings, registry, storage)
        self.slots = settings.fast_animate_slots
        self._free = threading.BoundedSemaphore(max(1, self.slots))
        self._busy = 0
        self._lock = threading.Lock()
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, self.slots),
                                                           thread_name_prefix="psfa-fast-animate")
        self.worker = f"api@{socket.gethostname()}:{os.getpid()}"
        self.ran = 0
        self.fell_back = 0
        self._stopped = False

    @property
    def enabled(self) -> bool:
        return self.slots > 0 and self.settings.fast_animate_max_s > 0

    def start(self) -> None:
        """Load the models in the background (worker/warm.py); until then jobs go to the queue. Start the
        child process that aligns transcripts (:class:`~psfa.audio.alignment.AlignerProcess`)."""
        if self.enabled:
            from worker import warm

            self.ctx.aligner = AlignerProcess()
            threading.Thread(target=self.ctx.aligner.warm, name="psfa-aligner-warm", daemon=True).start()
            warm.start(self.ctx)

    def stop(self) -> None:
        """Take no more jobs, wait for the animations in flight (their clients wait for them too)."""
        with self._lock:
            self._stopped = True
        self._pool.shutdown(wait=True)
        if self.ctx.aligner is not None:
            self.ctx.aligner.close()

    def status(self) -> dict[str, Any]:
        """For ``GET /v1/health``: whether it runs, is warm, and how busy it is."""
        return {"enabled": self.enabled, "warm": self.ctx.warm.ready, "slots": self.slots, "busy": self._busy,
                "max_seconds": self.settings.fast_animate_max_s, "ran": self.ran, "queued_instead": self.fell_back}

    def eligible(self, job: Job) -> bool:
        """A short animate job with fast outputs only (its length known from the upload or its text)."""
        if not self.enabled or job.kind != "animate":
            return False
        inp = job.input or {}
        if not set(inp.get("outputs") or ["npz"]) <= set(self.settings.fast_animate_outputs):
            return False
        if inp.get("closures") == "recognise":  # speech recognition first: seconds, not milliseconds
            return False
        if inp.get("source") == "audio":
            return float(inp.get("duration_s") or 1e9) <= self.settings.fast_animate_max_s
        if inp.get("source") == "text":
            return len(inp.get("text") or "") <= self.settings.fast_animate_max_s * _CHARS_PER_SECOND
        return False

    def submit(self, job: Job) -> concurrent.futures.Future | None:
        """Claim and run ``job`` here; None (publish it instead) when it is not eligible, no slot is free,
        the models are not loaded yet or the claim is refused. The future's result is the outcome
        (``succeeded``, ``failed``, ``canceled``)."""
        if not self.eligible(job):
            return None
        if not self.ctx.warm.ready or not self._free.acquire(blocking=False):
            self.fell_back += 1
            return None
        from worker.runtime import JobRun

        with self._lock:  # stop() cannot come between the claim and the submit
            if self._stopped:
                self._free.release()
                return None
            run = JobRun(self.ctx, job.id, self.worker)
            try:
                run.claim()
            except jobstate.ClaimRefused as e:
                log.info("fast path: %s; publishing instead", e)
                self._free.release()
                self.fell_back += 1
                return None
            except Exception:  # e.g. the database busy: the queue path takes the job as usual
                log.warning("fast path: could not claim %s; publishing instead", job.id, exc_info=True)
                self._free.release()
                self.fell_back += 1
                return None
            self._busy += 1
            return self._pool.submit(self._run, run)

    def _run(self, run) -> str:
        from worker.animate import run_animate
        from worker.tasks import run_claimed

        try:
            outcome = run_claimed(self.celery, self.ctx, run, run_animate)
            self.ran += 1
            return outcome
        except Exception:  # after the job's state was written (e.g. the webhook's publish)
            log.exception("fast path: job %s ended with an error after its state was written", run.job_id)
            return "error"
        finally:
            self._done()

    def _done(self) -> None:
        with self._lock:
            self._busy -= 1
        self._free.release()
