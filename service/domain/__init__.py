"""The service's domain layer, shared by the API, the dashboard and the worker: where artifacts live in
the store (:mod:`.keys`). Nothing here speaks HTTP or Celery."""
