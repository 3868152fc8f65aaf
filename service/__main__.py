"""``python -m service`` (``make up``): the API (uvicorn), one Celery worker subprocess on both queues
and the dashboard, on one machine with the embedded defaults (SQLite, filesystem broker, local
storage). In development the first start creates an admin key and a demo tenant key and prints them
once. Ctrl-C stops both processes. The worker is supervised (service/supervisor.py): if it dies it is
started again with a backoff, and its state shows in ``GET /v1/health`` and on the admin overview.

``python -m service --no-worker`` runs the API alone (several machines: see docs/deploy.md);
``python -m service migrate`` applies the registry migrations; ``python -m service create-key --tenant T``
creates a tenant (if needed) and prints a new API key for it.
"""

from __future__ import annotations

import argparse
import functools
import logging
import os
import signal
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import uvicorn
from pydantic import ValidationError

from psfa.settings import Settings, get_settings
from service.app import create_app
from service.auth import bootstrap_dev_keys
from service.registry.db import Registry
from service.supervisor import SupervisorStateFile, WorkerSupervisor, expire_leases_of

log = logging.getLogger("service")

#: seconds a stop (Ctrl-C, SIGTERM) waits for requests in flight before closing their connections
GRACEFUL_SHUTDOWN_S = 30
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
#: set by a parent that supervises the embedded worker (its pid), for its API processes
_SUPERVISED_ENV = "PSFA_INTERNAL_SUPERVISOR_PID"


def _die_with_parent() -> Callable[[], object] | None:
    """For the child: ask Linux to send SIGTERM when the thread that started it dies (uvicorn re-raises
    SIGTERM after its graceful shutdown, so the parent's ``finally`` does not run in that case). libc's
    ``prctl`` is resolved here, in the parent: the forked child (the API process has threads) only makes
    the C call, no import and no Python-level locking. None where there is no ``prctl`` (not Linux: the
    ``finally`` below still stops the worker on Ctrl-C)."""
    try:
        import ctypes

        prctl = ctypes.CDLL("libc.so.6", use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    return functools.partial(prctl, 1, int(signal.SIGTERM))  # PR_SET_PDEATHSIG


def start_worker(concurrency: int) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "worker", "--queues", "cpu,train", "--concurrency", str(concurrency),
           "--name", "psfa-embedded@%h"]
    # own session: Ctrl-C reaches only the API, which then stops the worker once (warm shutdown)
    return subprocess.Popen(cmd, env=os.environ.copy(), start_new_session=True, preexec_fn=_die_with_parent())


def load_settings(parser: argparse.ArgumentParser) -> Settings:
    """The settings, or exit with status 2 and one line per refused value (e.g. the development secret
    outside ``PSFA_ENV=development``): a configuration error, not a crash with a traceback."""
    try:
        return get_settings()
    except ValidationError as e:
        lines = [(".".join(map(str, err["loc"])) + ": " if err["loc"] else "") +
                 err["msg"].removeprefix("Value error, ") for err in e.errors()]
        parser.exit(2, "python -m service: invalid settings:\n  " + "\n  ".join(lines) + "\n")


def supervise_worker(settings: Settings, registry: Registry, state_file: Path | None = None) -> WorkerSupervisor:
    """Start the embedded worker under a :class:`WorkerSupervisor` that restarts it when it dies (its
    state also written to ``state_file`` for API processes other than this one)."""
    supervisor = WorkerSupervisor(lambda: start_worker(settings.worker_concurrency),
                                  on_exit=lambda pid: expire_leases_of(registry, pid), state_file=state_file)
    supervisor.start()
    return supervisor


def supervisor_state_file(settings: Settings) -> Path:
    """Where the supervisor of ``python -m service`` writes its state for its API processes."""
    return settings.data_dir / "run" / "embedded-worker.json"


def access_log(settings: Settings) -> bool:
    """uvicorn's per-request access log: ``PSFA_ACCESS_LOG``, else only at ``PSFA_LOG_LEVEL=DEBUG``."""
    return settings.access_log if settings.access_log is not None else settings.log_level.upper() == "DEBUG"


def served_app(settings: Settings):
    """The app of a serving process: :func:`create_app` (migrations done by the parent) whose fast
    path for short animations loads its models when the server starts."""
    app = create_app(settings, migrate=False)
    # started by the app's lifespan (a startup event handler would never run beside a lifespan)
    app.state.serve_fast_path = True
    return app


def api_process_app():
    """The app factory of each API process when ``PSFA_API_WORKERS`` > 1 (uvicorn imports
    ``service.__main__:api_process_app`` in every process it starts). The embedded worker's state
    comes from the parent's supervisor through :func:`supervisor_state_file`."""
    settings = get_settings()
    logging.basicConfig(level=settings.log_level, format=LOG_FORMAT)
    app = served_app(settings)
    app.state.worker_supervisor = None
    if os.environ.get(_SUPERVISED_ENV) == str(os.getppid()):
        app.state.worker_supervisor = SupervisorStateFile(supervisor_state_file(settings), os.getppid())
    return app


def serve(settings: Settings, app) -> None:
    """uvicorn: this process serves ``app``, or ``PSFA_API_WORKERS`` processes each serve their own
    (:func:`api_process_app`) on the same socket."""
    # request bodies are paced by the app (service.app.BodyLimits: 408 for a slow loris); a stop
    # waits this long for open requests (a slow download, say) before it closes their connections
    options: dict[str, Any] = dict(host=settings.host, port=settings.port, log_level=settings.log_level.lower(),
                   timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S, access_log=access_log(settings))
    if settings.api_workers > 1:
        uvicorn.run("service.__main__:api_process_app", factory=True, workers=settings.api_workers, **options)
    else:
        uvicorn.run(app, **options)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m service", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--no-worker", action="store_true", help="do not start the embedded worker")
    sub = parser.add_subparsers(dest="command")
    sub.add_parser("migrate", help="apply the registry migrations and exit")
    ck = sub.add_parser("create-key", help="create an API key (and its tenant if new); prints the key once")
    ck.add_argument("--tenant", required=True, help="tenant id, e.g. acme")
    ck.add_argument("--name", default="", help="tenant display name for a new tenant")
    ck.add_argument("--admin", action="store_true")
    args = parser.parse_args(argv)
    settings = load_settings(parser)
    logging.basicConfig(level=settings.log_level, format=LOG_FORMAT)
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    registry = Registry(settings.resolved_database_url)
    registry.upgrade()
    if args.command == "migrate":
        registry.dispose()
        return
    if args.command == "create-key":
        from service.auth import create_key, create_tenant
        from service.registry.models import Tenant

        with registry.session() as s:
            exists = s.get(Tenant, args.tenant) is not None
        if not exists:
            create_tenant(registry, args.name or args.tenant, args.tenant)
        secret, _ = create_key(registry, args.tenant, "cli", is_admin=args.admin)
        registry.dispose()
        sys.stdout.write(secret + "\n")
        return
    keys = bootstrap_dev_keys(registry, settings)
    registry.dispose()
    if keys:
        # shown exactly once: only their hashes are stored
        sys.stdout.write(
            "\n  PSFA development keys (shown once, store them now):\n"
            f"    admin: {keys['admin']}\n    demo:  {keys['demo']}\n"
            f"  API:       http://{settings.host}:{settings.port}/v1   (docs: /docs)\n"
            f"  Dashboard: http://{settings.host}:{settings.port}/dashboard\n\n")
        sys.stdout.flush()
    several = settings.api_workers > 1
    app = served_app(settings) if not several else None
    supervisor = None
    if not args.no_worker and settings.embedded_worker:
        registry = app.state.registry if app is not None else Registry(settings.resolved_database_url)
        supervisor = supervise_worker(settings, registry, supervisor_state_file(settings) if several else None)
        os.environ[_SUPERVISED_ENV] = str(os.getpid())  # the API processes read its state file
    if app is not None:
        app.state.worker_supervisor = supervisor
    try:
        serve(settings, app)
    finally:
        if supervisor is not None:
            supervisor.stop()


if __name__ == "__main__":
    main()
