"""Request-scoped access to what ``create_app`` put on ``app.state`` (no globals)."""

from __future__ import annotations

from fastapi import Request
from celery import Celery

from psfa.settings import Settings
from service.registry.db import Registry
from service.storage import Storage


def get_registry(request: Request) -> Registry:
    return request.app.state.registry


def get_storage(request: Request) -> Storage:
    return request.app.state.storage


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_celery(request: Request) -> Celery:
    return request.app.state.celery
