"""The service's domain layer, shared by the API, the dashboard and the worker: where artifacts live in
the store (:mod:`.keys`) and which task and queue run each kind of job (:mod:`.routing`). Nothing here
speaks HTTP."""
