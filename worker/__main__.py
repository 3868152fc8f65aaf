"""``python -m worker [--queues cpu,train] [--concurrency N] [--name NAME]``: one Celery worker."""

from __future__ import annotations

import argparse
import logging
import socket

from psfa.settings import get_settings
from service.domain.routing import QUEUES
from worker.celery_app import create_celery_app


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m worker", description=__doc__)
    parser.add_argument("--queues", default=",".join(QUEUES), help="comma-separated queues (cpu, train)")
    parser.add_argument("--concurrency", type=int, default=None, help="processes (default PSFA_WORKER_CONCURRENCY)")
    parser.add_argument("--name", default=None, help="node name (default psfa-<queues>@<host>)")
    parser.add_argument("--pool", default="prefork", choices=["prefork", "solo", "threads"])
    args = parser.parse_args(argv)
    settings = get_settings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    app = create_celery_app(settings)
    name = args.name or f"psfa-{args.queues.replace(',', '-')}@{socket.gethostname()}"
    app.worker_main(["worker", "-Q", args.queues, "-c", str(args.concurrency or settings.worker_concurrency),
                     "-n", name, "-P", args.pool, "--loglevel", settings.log_level, "--without-gossip",
                     "--without-mingle"])


if __name__ == "__main__":
    main()
