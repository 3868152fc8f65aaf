"""FastAPI application factory: everything the app needs hangs on ``app.state`` (no globals)."""

from __future__ import annotations

import asyncio
import logging
import re
from array import array
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from itertools import accumulate

from fastapi import FastAPI
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

import psfa
from psfa.settings import Settings, get_settings
from service import problems
from service.auth import KeyCache
from service.domain.problems import problem_body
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


class BodyRefused(Exception):
    """Raised from a wrapped ``receive`` when the request body is refused while it arrives; answered
    with the problem ``code`` and ``Connection: close`` (the rest of the body is never read)."""

    code = "bad-request"

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class BodyTooLarge(BodyRefused):
    """The request body passed its byte limit (413)."""

    code = "payload-too-large"


class BodyTooSlow(BodyRefused):
    """The request body stalled or trickles in below the minimum rate: a slow-loris client (408)."""

    code = "request-timeout"


@dataclass(frozen=True)
class BodyPace:
    """How slowly a request body may arrive. ``idle_s``: the longest wait for its next piece;
    ``min_rate``: the slowest average rate in bytes/s once ``grace_s`` passed since the app started
    reading it (0: no rate check). A body slower than that holds a connection for at most about
    ``grace_s + idle_s`` seconds."""

    idle_s: float = 30.0
    min_rate: float = 1024.0
    grace_s: float = 10.0

    def describe(self) -> str:
        rate = f" or arrive slower than {self.min_rate:g} bytes/s after {self.grace_s:g} s" if self.min_rate else ""
        return f"the request body stalled for {self.idle_s:g} s{rate}"


def _header(scope: Scope, name: bytes) -> bytes | None:
    for key, value in scope["headers"]:
        if key == name:
            return value
    return None


def _bodiless(scope: Scope) -> bool:
    """True when the request has no body: neither ``Transfer-Encoding`` nor a non-zero
    ``Content-Length`` (HTTP/1.1 framing), as for nearly every GET."""
    for key, value in scope["headers"]:
        if key == b"transfer-encoding" or (key == b"content-length" and value != b"0"):
            return False
    return True


def _media_type(scope: Scope) -> str:
    """The request's Content-Type without parameters, lower case ('' when absent)."""
    return (_header(scope, b"content-type") or b"").split(b";")[0].strip().decode("latin-1").lower()


def _is_json(media_type: str) -> bool:
    return media_type == "application/json" or (media_type.startswith("application/")
                                                and media_type.endswith("+json"))


def _size_text(n: int) -> str:
    return f"{n // (1024 * 1024)} MB" if n % (1024 * 1024) == 0 else f"{n / 1024:.0f} KB"


def _limited(receive: Receive, limit: int, detail: str, pace: BodyPace) -> Receive:
    """``receive`` that counts body bytes as they arrive and raises BodyTooLarge past ``limit``, and
    BodyTooSlow when the next piece does not come within ``pace`` (a stalled or trickling body). Once
    the body is complete it defers to the server without a timeout (waiting for a disconnect is fine)."""
    count = 0
    start: float | None = None
    done = False
    refused: BodyRefused | None = None

    async def _receive() -> Message:
        nonlocal count, start, done, refused
        if refused is not None:  # refused already: never read another byte
            raise refused
        if done:
            return await receive()
        loop = asyncio.get_running_loop()
        now = loop.time()
        start = now if start is None else start
        timeout = pace.idle_s
        if pace.min_rate:  # the next piece must come before the average rate falls below min_rate
            timeout = min(timeout, max(0.01, start + pace.grace_s + count / pace.min_rate - now))
        try:
            message = await asyncio.wait_for(receive(), timeout)
        except TimeoutError:
            refused = BodyTooSlow(f"{pace.describe()} ({count} bytes in {loop.time() - start:.1f} s)")
            raise refused from None
        if message["type"] == "http.request":
            count += len(message.get("body", b""))
            if count > limit:
                refused = BodyTooLarge(detail)
                raise refused
            done = not message.get("more_body", False)
        return message

    return _receive


async def _read_body(receive: Receive) -> bytes:
    """The whole request body from ``receive`` (a limited one: raises BodyRefused past its limits)."""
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
    is read. A body that stalls or trickles in slower than ``pace`` (slow loris) gets 408
    ``request-timeout`` the same way, so it holds its connection for a bounded time (the event loop
    serves other requests meanwhile). JSON bodies (small) are read whole first and refused with 400
    ``json-too-deep`` when nested deeper than ``json_depth``, so no parser in the app recurses on them."""

    def __init__(self, app: ASGIApp, upload_bytes: int, json_bytes: int, json_depth: int,
                 pace: BodyPace | None = None) -> None:
        self.app = app
        self.upload_bytes = upload_bytes
        self.json_bytes = json_bytes
        self.json_depth = json_depth
        self.pace = pace or BodyPace()

    def _limit(self, scope: Scope, media_type: str) -> tuple[int, str]:
        """(limit in bytes, 413 detail) for this request."""
        if media_type == "multipart/form-data" and (scope["method"], scope["path"]) in UPLOAD_ROUTES:
            return self.upload_bytes + _MULTIPART_SLACK, f"uploads are limited to {_size_text(self.upload_bytes)}"
        return self.json_bytes, (f"request bodies other than multipart uploads are limited to "
                                 f"{_size_text(self.json_bytes)}")

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or _bodiless(scope):  # nothing to bound (a GET, a poll): no wrapping
            await self.app(scope, receive, send)
            return
        media_type = _media_type(scope)
        limit, detail = self._limit(scope, media_type)
        declared = _header(scope, b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _answer(scope, send, "payload-too-large", detail, close=True)
            return
        receive = _limited(receive, limit, detail, self.pace)
        if _is_json(media_type) and (declared not in (None, b"0") or _header(scope, b"transfer-encoding")):
            try:
                body = await _read_body(receive)
            except BodyRefused as e:
                await _answer(scope, send, e.code, e.detail, close=True)
                return
            except ClientDisconnect:
                return
            depth = await run_in_threadpool(json_depth, body) if len(body) > _THREAD_SCAN_BYTES else json_depth(body)
            if depth > self.json_depth:
                await _answer(scope, send, "json-too-deep",
                              f"JSON bodies may nest arrays and objects at most {self.json_depth} deep")
                return
            receive = _replay(body, receive)
        await self._call_streaming(scope, receive, send)

    async def _call_streaming(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Run the app; once ``receive`` raised BodyRefused, drop whatever the app answers and send the
        refusal (413 or 408)."""
        state: dict = {"refused": None, "started": False}

        async def _receive() -> Message:
            try:
                return await receive()
            except BodyRefused as e:
                state["refused"] = e
                raise

        async def _send(message: Message) -> None:
            if state["refused"] is not None:
                return  # the app's answer to a cut-off body (a parse error) is replaced by the refusal
            if message["type"] == "http.response.start":
                state["started"] = True
            await send(message)

        try:
            await self.app(scope, _receive, _send)
        except BodyRefused as e:
            state["refused"] = e
        except Exception:
            if state["refused"] is None:
                raise
            log.debug("error after the body was refused on %s %s", scope["method"], scope["path"], exc_info=True)
        refused = state["refused"]
        if refused is not None:
            if state["started"]:
                raise type(refused)(f"{refused.detail} after the response started")
            log.info("refused the body of %s %s: %s", scope["method"], scope["path"], refused.detail)
            await _answer(scope, send, refused.code, refused.detail, close=True)


async def _answer(scope: Scope, send: Send, code: str, detail: str, close: bool = False) -> None:
    """Send a problem+json answer from a middleware; ``close`` ends the connection after it (the rest of
    the body is never read)."""
    body = {**problem_body(code, detail), "instance": scope["path"]}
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
                              "Errors are RFC 9457 problem+json with stable `type` URIs.",
                  lifespan=_lifespan)
    app.state.settings = settings
    app.state.registry = registry
    app.state.storage = open_storage(settings.resolved_storage_url)
    app.state.celery = create_celery_app(settings)
    app.state.key_cache = KeyCache(settings.auth_cache_s)
    app.state.fast_animate = None
    if settings.fast_animate_slots and settings.fast_animate_max_s:  # started by the serving process
        from service.fast_animate import FastAnimator

        app.state.fast_animate = FastAnimator(settings, registry, app.state.storage, app.state.celery)
    problems.install(app)
    if settings.poll_fast_path:  # innermost of ours: a poll it answers is still covered by the two below
        from service.poll import PollFastPath

        app.add_middleware(PollFastPath, registry=registry, key_cache=app.state.key_cache)
    app.add_middleware(BodyLimits, upload_bytes=settings.max_upload_bytes, json_bytes=settings.max_json_bytes,
                       json_depth=settings.max_json_depth,
                       pace=BodyPace(settings.body_idle_timeout_s, settings.body_min_rate_bytes_s,
                                     settings.body_rate_grace_s))
    app.add_middleware(ProblemOnError)  # outermost of ours: also covers BodyLimits

    from service.routes import animations, artifacts, health, jobs, session, stream, subjects, tenants

    for module in (health, subjects, animations, jobs, artifacts, tenants, session, stream):
        app.include_router(module.router)
    try:
        from service.dashboard import install as install_dashboard
    except ImportError:
        log.info("no dashboard module; serving the API only")
    else:
        install_dashboard(app)

    return app


@asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    """At start, the fast path's warm-up when the serving process asked for it
    (``app.state.serve_fast_path``, set by ``service.__main__.served_app``; an app under test starts
    it itself); at shutdown the in-process animations and streams finish, then the registry's
    connections close."""
    if app.state.fast_animate is not None and getattr(app.state, "serve_fast_path", False):
        app.state.fast_animate.start()
    yield
    if app.state.fast_animate is not None:
        app.state.fast_animate.stop()  # animations in flight finish first
    if getattr(app.state, "stream_engine", None) is not None:
        app.state.stream_engine.stop()
    app.state.registry.dispose()
