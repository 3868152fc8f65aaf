"""Request-scoped access to what ``create_app`` put on ``app.state`` (no globals).

They are ``async``: FastAPI runs a plain ``def`` dependency in the thread pool, a hop (a lock, a thread
wake-up and a callback into the event loop) that costs more than the attribute read itself."""

from __future__ import annotations

from celery import Celery
from fastapi import Request

from psfa.settings import Settings
from service.registry.db import Registry
from service.storage import Storage


async def get_registry(request: Request) -> Registry:
    return request.app.state.registry


async def get_storage(request: Request) -> Storage:
    return request.app.state.storage


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_celery(request: Request) -> Celery:
    return request.app.state.celery
