"""The service's domain layer, shared by the API, the dashboard and the worker: where artifacts live in
the store (:mod:`.keys`), which task and queue run each kind of job (:mod:`.routing`), how a job is
built (:mod:`.jobs`) and shown (:mod:`.envelopes`), and the problems errors are reported as
(:mod:`.problems`). Nothing here is a route, an app or a web framework import."""
