"""The API's RFC 9457 ``application/problem+json`` answers: the exception handlers that turn every error
into a problem (the catalogue of codes and :class:`Problem` are in service/domain/problems.py).
"""

from __future__ import annotations

import logging

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import InternalError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from psfa.errors import UserError
from service.domain.problems import PROBLEM_JSON, Problem, problem_body, problem_from_user_error
from service.registry.db import is_outage, outage_reason
from service.storage.base import StorageUnavailable

log = logging.getLogger(__name__)


def problem_response(body: dict, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse(body, status_code=int(body["status"]), media_type=PROBLEM_JSON, headers=headers)


_STATUS_CODES = {400: "bad-request", 401: "unauthorized", 403: "forbidden", 404: "not-found",
                 405: "method-not-allowed", 406: "not-acceptable", 409: "conflict", 413: "payload-too-large",
                 415: "unsupported-media-type", 416: "range-not-satisfiable", 503: "unavailable"}


def install(app: FastAPI) -> None:
    """Register the handlers that turn every error into problem+json."""

    @app.exception_handler(Problem)
    async def _problem(request: Request, exc: Problem) -> JSONResponse:
        return problem_response({**exc.body, "instance": request.url.path}, exc.headers)

    @app.exception_handler(UserError)
    async def _user_error(request: Request, exc: UserError) -> JSONResponse:
        return problem_response({**problem_from_user_error(exc), "instance": request.url.path})

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
                  for e in exc.errors()]
        if any(e["type"] == "json_invalid" for e in errors):
            body = problem_body("malformed-json", "the request body is not valid JSON", errors=errors)
        elif any(e["loc"][-1:] in (["file"], ["video"], ["audio"]) and e["type"] == "missing" for e in errors):
            body = problem_body("missing-file", "a file field is required", errors=errors)
        else:
            body = problem_body("validation-error", "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                                                             for e in errors)[:2000], errors=errors)
        return problem_response({**body, "instance": request.url.path})

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = _STATUS_CODES.get(exc.status_code, "bad-request" if exc.status_code < 500 else "internal-error")
        body = problem_body(code, str(exc.detail) if exc.detail else None, status=exc.status_code)
        return problem_response({**body, "instance": request.url.path}, getattr(exc, "headers", None))

    install_unavailable(app)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error on %s %s", request.method, request.url.path)
        return problem_response({**problem_body("internal-error", "an unexpected error occurred"),
                                 "instance": request.url.path})


#: seconds a client is asked to wait (``Retry-After``) after a 503 ``*-unavailable``
UNAVAILABLE_RETRY_AFTER_S = 5


def install_unavailable(app: FastAPI) -> None:
    """Outages of what the API writes to answer 503 with ``Retry-After``, not 500: a failed write to the
    artifact store (``storage-unavailable``) and a database that cannot be used (``database-unavailable``:
    read-only, locked past the busy timeout, disk I/O, full, unreachable; see ``registry.db.is_outage``)."""
    retry = {"Retry-After": str(UNAVAILABLE_RETRY_AFTER_S)}

    @app.exception_handler(StorageUnavailable)
    async def _storage(request: Request, exc: StorageUnavailable) -> JSONResponse:
        log.warning("storage unavailable on %s %s: %s", request.method, request.url.path, exc)
        body = problem_body("storage-unavailable", f"{exc}; retry later")
        return problem_response({**body, "instance": request.url.path}, retry)

    async def _database(request: Request, exc: Exception) -> JSONResponse:
        if not is_outage(exc):
            raise exc  # a bug, not an outage: the generic 500 below
        reason = "timeout" if isinstance(exc, PoolTimeout) else outage_reason(exc)
        log.warning("database unavailable (%s) on %s %s: %s", reason, request.method, request.url.path,
                    getattr(exc, "orig", exc))
        body = problem_body("database-unavailable", f"the database cannot be used ({reason}); retry later",
                            reason=reason)
        return problem_response({**body, "instance": request.url.path}, retry)

    for error in (OperationalError, InternalError, PoolTimeout):  # InternalError: PostgreSQL read-only (25006)
        app.add_exception_handler(error, _database)
