"""FastAPI application factory: everything the app needs hangs on ``app.state`` (no globals)."""

from __future__ import annotations

import logging
import re
from array import array
from itertools import accumulate

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import psfa
from psfa.settings import Settings, get_settings
from service import problems
from service.auth import KeyCache
from service.registry.db import Registry
from service.storage import open_storage
from service.uploads import sweep_spool

log = logging.getLogger(__name__)

#: multipart overhead allowed above settings.max_upload_bytes before an upload body is refused
_MULTIPART_SLACK = 1024 * 1024
#: (method, path) of the routes that take multipart uploads; every other body gets settings.max_json_bytes
UPLOAD_ROUTES = frozenset({("POST", "/v1/subjects"), ("POST", "/v1/animations")})
#: JSON bodies above this many bytes have their nesting measured in a worker thread, off the event loop
_THREAD_SCAN_BYTES = 64 * 1024

# a JSON string (escapes included; an unterminated one runs to the end): matched in linear time
_JSON_STRING = re.compile(rb'"(?:[^"\\]++|\\.)*+(?:"|\\?\Z)', re.S)
_BRACKETS = b"[]{}"
_NOT_BRACKETS = bytes(b for b in range(256) if b not in _BRACKETS)
_DEPTH_STEPS = bytes.maketrans(_BRACKETS, b"\x01\xff\x01\xff")  # open: +1, close: -1 (as int8)


def json_depth(body: bytes) -> int:
    """The deepest nesting of arrays and objects in the JSON text ``body`` (``[]`` -> 1), counted without
    parsing or recursion; brackets inside strings do not count. Linear in ``len(body)``."""
    steps = _JSON_STRING.sub(b"", body).translate(_DEPTH_STEPS, _NOT_BRACKETS)
    return max(accumulate(array("b", steps)), default=0)


class BodyTooLarge(Exception):
    """Raised from a wrapped ``receive`` once the request body passes its limit."""


def _header(scope: Scope, name: bytes) -> bytes | None:
    for key, value in scope["headers"]:
        if key == name:
            return value
    return None


def _media_type(scope: Scope) -> str:
    """The request's Content-Type without parameters, lower case ('' when absent)."""
    return (_header(scope, b"content-type") or b"").split(b";")[0].strip().decode("latin-1").lower()


def _is_json(media_type: str) -> bool:
    return media_type == "application/json" or (media_type.startswith("application/")
                                                and media_type.endswith("+json"))


def _size_text(n: int) -> str:
    return f"{n // (1024 * 1024)} MB" if n % (1024 * 1024) == 0 else f"{n / 1024:.0f} KB"


def _limited(receive: Receive, limit: int) -> Receive:
    """``receive`` that counts body bytes as they arrive and raises BodyTooLarge past ``limit``."""
    count = 0

    async def _receive() -> Message:
        nonlocal count
        if count > limit:  # refused already: never read another byte
            raise BodyTooLarge(f"the body passed {limit} bytes")
        message = await receive()
        if message["type"] == "http.request":
            count += len(message.get("body", b""))
            if count > limit:
                raise BodyTooLarge(f"the body passed {limit} bytes")
        return message

    return _receive


async def _read_body(receive: Receive) -> bytes:
    """The whole request body from ``receive`` (a limited one: raises BodyTooLarge past its limit)."""
    chunks = []
    while True:
        message = await receive()
        if message["type"] != "http.request":  # the client went away
            raise ClientDisconnect()
        chunks.append(message.get("body", b""))
        if not message.get("more_body", False):
            return b"".join(chunks)


def _replay(body: bytes, receive: Receive) -> Receive:
    """``receive`` that hands out ``body`` once, then defers to the server (disconnects)."""
    sent = False

    async def _receive() -> Message:
        nonlocal sent
        if sent:
            return await receive()
        sent = True
        return {"type": "http.request", "body": body, "more_body": False}

    return _receive


class BodyLimits:
    """Bound every request body as it arrives, with or without Content-Length (chunked): multipart
    bodies of the UPLOAD_ROUTES to ``upload_bytes`` (+ multipart slack), all others to ``json_bytes``.
    Past the limit the answer is 413 ``payload-too-large`` with ``Connection: close`` and nothing more
    is read. JSON bodies (small) are read whole first and refused with 400 ``json-too-deep`` when nested
    deeper than ``json_depth``, so no parser in the app recurses on them."""

    def __init__(self, app: ASGIApp, upload_bytes: int, json_bytes: int, json_depth: int) -> None:
        self.app = app
        self.upload_bytes = upload_bytes
        self.json_bytes = json_bytes
        self.json_depth = json_depth

    def _limit(self, scope: Scope, media_type: str) -> tuple[int, str]:
        """(limit in bytes, 413 detail) for this request."""
        if media_type == "multipart/form-data" and (scope["method"], scope["path"]) in UPLOAD_ROUTES:
            return self.upload_bytes + _MULTIPART_SLACK, f"uploads are limited to {_size_text(self.upload_bytes)}"
        return self.json_bytes, (f"request bodies other than multipart uploads are limited to "
                                 f"{_size_text(self.json_bytes)}")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        media_type = _media_type(scope)
        limit, detail = self._limit(scope, media_type)
        declared = _header(scope, b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _answer(scope, send, "payload-too-large", detail, close=True)
            return
        receive = _limited(receive, limit)
        if _is_json(media_type) and (declared not in (None, b"0") or _header(scope, b"transfer-encoding")):
            try:
                body = await _read_body(receive)
            except BodyTooLarge:
                await _answer(scope, send, "payload-too-large", detail, close=True)
                return
            except ClientDisconnect:
                return
            depth = await run_in_threadpool(json_depth, body) if len(body) > _THREAD_SCAN_BYTES else json_depth(body)
            if depth > self.json_depth:
                await _answer(scope, send, "json-too-deep",
                              f"JSON bodies may nest arrays and objects at most {self.json_depth} deep")
                return
            receive = _replay(body, receive)
        await self._call_streaming(scope, receive, send, detail)

    async def _call_streaming(self, scope: Scope, receive: Receive, send: Send, detail: str) -> None:
        """Run the app; once ``receive`` raised BodyTooLarge, drop whatever the app answers and send 413."""
        state = {"exceeded": False, "started": False}

        async def _receive() -> Message:
            try:
                return await receive()
            except BodyTooLarge:
                state["exceeded"] = True
                raise

        async def _send(message: Message) -> None:
            if state["exceeded"]:
                return  # the app's answer to a cut-off body (a parse error) is replaced by the 413
            if message["type"] == "http.response.start":
                state["started"] = True
            await send(message)

        try:
            await self.app(scope, _receive, _send)
        except BodyTooLarge:
            state["exceeded"] = True
        except Exception:
            if not state["exceeded"]:
                raise
            log.debug("error after the body limit on %s %s", scope["method"], scope["path"], exc_info=True)
        if state["exceeded"]:
            if state["started"]:
                raise BodyTooLarge("the body passed its limit after the response started")
            await _answer(scope, send, "payload-too-large", detail, close=True)


async def _answer(scope: Scope, send: Send, code: str, detail: str, close: bool = False) -> None:
    """Send a problem+json answer from a middleware; ``close`` ends the connection after it (the rest of
    the body is never read)."""
    body = {**problems.problem_body(code, detail), "instance": scope["path"]}
    response = problems.problem_response(body, {"Connection": "close"} if close else None)
    await response(scope, _no_receive, send)


async def _no_receive() -> Message:
    return {"type": "http.disconnect"}


class ProblemOnError:
    """Turn any exception that escapes the app into a problem+json 500 (``internal-error``) when no
    response has started yet, and do not re-raise it: the server then keeps the connection open for
    the next request. (Starlette's ServerErrorMiddleware re-raises, and uvicorn closes the connection.)"""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = False

        async def _send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, receive, _send)
        except Exception:
            log.exception("unhandled error on %s %s", scope["method"], scope["path"])
            if started:
                raise  # half a response is out: only dropping the connection tells the client
            await _answer(scope, send, "internal-error", "an unexpected error occurred")


def create_app(settings: Settings | None = None, migrate: bool = True) -> FastAPI:
    """The API app for ``settings``. ``migrate`` applies the registry migrations first."""
    settings = settings or get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    sweep_spool(settings)  # spool files of uploads cut off by a crash
    from worker.celery_app import create_celery_app

    registry = Registry(settings.resolved_database_url)
    if migrate:
        registry.upgrade()
    app = FastAPI(title="PSFA", version=psfa.__version__,
                  description="Personalized speech-driven 3D facial animation: enroll a subject from a "
                              "talking video, then animate any speech in that subject's style. "
                              "Errors are RFC 9457 problem+json with stable `type` URIs.")
    app.state.settings = settings
    app.state.registry = registry
    app.state.storage = open_storage(settings.resolved_storage_url)
    app.state.celery = create_celery_app(settings)
    app.state.key_cache = KeyCache(settings.auth_cache_s)
    problems.install(app)
    app.add_middleware(BodyLimits, upload_bytes=settings.max_upload_bytes, json_bytes=settings.max_json_bytes,
                       json_depth=settings.max_json_depth)
    app.add_middleware(ProblemOnError)  # outermost of ours: also covers BodyLimits

    from service.routes import animations, artifacts, health, jobs, session, subjects, tenants

    for module in (health, subjects, animations, jobs, artifacts, tenants, session):
        app.include_router(module.router)
    try:
        from service.dashboard import router as dashboard_router
    except ImportError:
        log.info("no dashboard module; serving the API only")
    else:
        app.include_router(dashboard_router)

    @app.on_event("shutdown")
    def _dispose() -> None:
        registry.dispose()

    return app
