"""``python -m service``: run the service on one machine with embedded defaults (``make up``)."""

from __future__ import annotations

import logging

import uvicorn

from psfa.settings import get_settings
from service.app import create_app


def main() -> None:
    settings = get_settings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port, log_level=settings.log_level.lower())


if __name__ == "__main__":
    main()
