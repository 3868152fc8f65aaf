"""The service's domain layer, shared by the API, the dashboard and the worker: where artifacts live in
the store (:mod:`.keys`), which task and queue run each kind of job (:mod:`.routing`), how a job is
built (:mod:`.jobs`) and shown (:mod:`.envelopes`). Nothing here is a route or an app."""
