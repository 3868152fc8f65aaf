"""The ``WS /v1/stream`` wire format (:mod:`psfa.streaming.frames`) and its reference client
(:mod:`psfa.streaming.client`, used by ``psfa stream`` and the streaming benchmark); the server side is
``service/streaming/``."""
