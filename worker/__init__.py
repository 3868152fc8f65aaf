"""Celery workers: thin tasks that call psfa and write progress and results to the registry."""
