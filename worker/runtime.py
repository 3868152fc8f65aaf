"""One attempt of one job inside a task: claim, lease renewal, progress, cancellation, finish.

``progress(stage, fraction)`` is the callback handed to psfa; it maps the fraction into the current
stage's percent window, writes progress at most every ``min_interval_s`` and raises
:class:`JobCanceled` once cancellation was requested, so psfa stops within one progress step.
"""

from __future__ import annotations

import logging
import shutil
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from service.registry import jobs as jobstate
from service.registry.models import Artifact, Job, JobStatus
from worker.context import WorkerContext

log = logging.getLogger(__name__)


class JobCanceled(BaseException):
    """Raised inside the job when its cancellation was requested. A BaseException, so that a broad
    ``except Exception`` in library code does not swallow it."""


class JobRun:
    def __init__(self, ctx: WorkerContext, job_id: str, worker: str, min_interval_s: float = 0.5) -> None:
        self.ctx = ctx
        self.job_id = job_id
        self.worker = worker
        self.lease_s = ctx.settings.job_lease_s
        self.min_interval_s = min_interval_s
        self._window = (0.0, 100.0)
        self._stage = "starting"
        self._percent = 0.0
        self._last_write = 0.0
        self._cancel = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.job: Job | None = None
        self.attempt = 0

    # claim / lease ----------------------------------------------------------------------------
    def claim(self) -> Job:
        """Raises jobstate.ClaimRefused for duplicates, finished, canceled or exhausted jobs."""
        c = jobstate.claim(self.ctx.registry, self.job_id, self.worker, self.lease_s)
        self.job, self.attempt = c.job, c.attempt
        self._set_current(self.job_id)
        self._thread = threading.Thread(target=self._renew_loop, name=f"lease-{self.job_id}", daemon=True)
        self._thread.start()
        return c.job

    def _renew_loop(self) -> None:
        while not self._stop.wait(self.lease_s / 3):
            try:
                if jobstate.renew(self.ctx.registry, self.job_id, self.worker, self.lease_s):
                    self._cancel.set()
            except Exception:  # a database hiccup must not kill the job; retry next tick
                log.warning("lease renewal of %s failed", self.job_id, exc_info=True)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self._set_current(None)

    def _set_current(self, job_id: str | None) -> None:
        """Show the job on this worker's heartbeat row (``hostname:pid`` -> hostname)."""
        from sqlalchemy import update

        from service.registry.models import WorkerHeartbeat

        try:
            with self.ctx.registry.session() as s:
                s.execute(update(WorkerHeartbeat).where(WorkerHeartbeat.hostname == self.worker.rsplit(":", 1)[0])
                          .values(current_job_id=job_id))
        except Exception:  # cosmetic; never fail a job for it
            log.debug("could not update the heartbeat row", exc_info=True)

    # progress / cancellation ------------------------------------------------------------------
    def check_canceled(self) -> None:
        if self._cancel.is_set():
            raise JobCanceled(self.job_id)

    @contextmanager
    def stage(self, name: str, start: float, end: float) -> Iterator[None]:
        """Run a stage mapped onto ``start..end`` percent; cancellation is checked before and after."""
        self.check_canceled()
        self._window = (start, end)
        self._write(name, start, force=True)
        self.log(f"stage {name}")
        yield
        self._write(name, end, force=True)
        self.check_canceled()

    def progress(self, stage: str, fraction: float) -> None:
        """The callback for psfa: ``progress(stage, fraction)``, fraction in [0, 1]."""
        lo, hi = self._window
        f = min(1.0, max(0.0, float(fraction)))
        self._write(stage, lo + (hi - lo) * f)
        self.check_canceled()

    def _write(self, stage: str, percent: float, force: bool = False) -> None:
        percent = max(self._percent, percent)  # never goes backwards
        now = time.monotonic()
        if not force and now - self._last_write < self.min_interval_s and stage == self._stage:
            self._percent = percent
            return
        self._stage, self._percent, self._last_write = stage, percent, now
        if jobstate.renew(self.ctx.registry, self.job_id, self.worker, self.lease_s, stage, percent):
            self._cancel.set()

    def log(self, message: str, level: str = "info") -> None:
        log.log(logging.getLevelName(level.upper()), "[%s] %s", self.job_id, message)
        jobstate.add_log(self.ctx.registry, self.job_id, message, level)

    # work folder ------------------------------------------------------------------------------
    def work_dir(self) -> Path:
        """A fresh folder for this attempt (a previous attempt's leftovers are removed)."""
        path = self.ctx.work_root / self.job_id
        shutil.rmtree(path, ignore_errors=True)
        path.mkdir(parents=True)
        return path

    def work_dir_path(self) -> Path:
        """This attempt's folder (made by :meth:`work_dir`)."""
        return self.ctx.work_root / self.job_id

    def cleanup(self) -> None:
        shutil.rmtree(self.ctx.work_root / self.job_id, ignore_errors=True)

    # finishing --------------------------------------------------------------------------------
    def succeed(self, output: dict, artifacts: Sequence[Artifact] = ()) -> bool:
        """Register the artifacts and mark success in one transaction: a job's outputs become visible
        together with its ``succeeded`` state, never before."""
        with self.ctx.registry.session() as s:
            job = s.get(Job, self.job_id)
            if job is None or job.status != JobStatus.running.value or job.worker != self.worker:
                return False
            for a in artifacts:
                s.add(a)
            jobstate._finish(s, job, JobStatus.succeeded, output=output)
        self.log("succeeded")
        return True

    def fail(self, problem: dict) -> bool:
        return jobstate.finish(self.ctx.registry, self.job_id, self.worker, JobStatus.failed, error=problem)

    def canceled(self) -> bool:
        from service.domain.problems import problem_body

        return jobstate.finish(self.ctx.registry, self.job_id, self.worker, JobStatus.canceled,
                               error=problem_body("canceled", "canceled by the user"))
