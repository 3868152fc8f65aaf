"""FastAPI application factory."""

from __future__ import annotations

from fastapi import FastAPI

import psfa
from psfa.settings import Settings, get_settings


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(title="PSFA", version=psfa.__version__,
                  description="Personalized speech-driven 3D facial animation: enroll a subject from a "
                              "talking video, then animate any speech in that subject's style.")
    app.state.settings = settings

    @app.get("/v1/health", operation_id="getHealth", tags=["system"])
    def health() -> dict:
        return {"status": "ok", "version": psfa.__version__}

    return app
