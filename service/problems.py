"""RFC 9457 ``application/problem+json`` errors with stable ``type`` URIs.

The type of a problem is ``https://psfa.dev/problems/<code>``; the ``code`` is the same stable string
that :class:`psfa.errors.UserError` carries, so a job that fails in the worker reports the same type
the API would have answered at upload.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import InternalError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

from psfa.errors import UserError
from service.registry.db import is_outage, outage_reason
from service.storage.base import StorageUnavailable

log = logging.getLogger(__name__)

PROBLEM_BASE = "https://psfa.dev/problems/"
PROBLEM_JSON = "application/problem+json"

#: Stable code -> (HTTP status, title). Unknown codes of a UserError default to 422.
PROBLEMS: dict[str, tuple[int, str]] = {
    "bad-request": (400, "Bad request"),
    "malformed-json": (400, "Malformed JSON body"),
    "json-too-deep": (400, "JSON body nested too deeply"),
    "validation-error": (422, "Request validation failed"),
    "unauthorized": (401, "Missing or invalid credentials"),
    "forbidden": (403, "Not allowed"),
    "csrf-failed": (403, "CSRF token missing or wrong"),
    "not-found": (404, "Not found"),
    "method-not-allowed": (405, "Method not allowed"),
    "not-acceptable": (406, "Not acceptable"),
    "conflict": (409, "Conflict"),
    "request-timeout": (408, "Request body too slow"),
    "payload-too-large": (413, "Upload too large"),
    "range-not-satisfiable": (416, "Range not satisfiable"),
    "idempotency-key-reused": (422, "Idempotency-Key reused with another request"),
    "missing-file": (422, "No file uploaded"),
    "unsupported-media-type": (415, "Unsupported media type"),
    "not-a-video": (415, "Not a video"),
    "not-audio": (415, "Not an audio file"),
    "corrupt-media": (422, "Media file cannot be decoded"),
    "invalid-media": (422, "Media file cannot be used"),
    "no-audio": (422, "The video has no audio track"),
    "too-short": (422, "Media too short"),
    "too-long": (422, "Media too long"),
    "no-face": (422, "No face found"),
    "multiple-faces": (422, "More than one face"),
    "face-too-small": (422, "Face too small"),
    "bad-input": (422, "Bad input"),
    "subject-not-ready": (409, "Subject has no style yet"),
    "job-not-cancelable": (409, "Job already finished"),
    "tts-failed": (422, "Text could not be spoken"),
    "canceled": (409, "Job canceled"),
    "no-base-model": (503, "The service has no base model for this preset"),
    "style-mismatch": (409, "Style code and checkpoint do not match"),
    "invalid-animation": (500, "The animation could not be built"),
    "worker-lost": (500, "The worker running the job was lost too often"),
    "timeout": (500, "The job ran past its time limit"),
    "internal-error": (500, "Internal error"),
    "unavailable": (503, "Service unavailable"),
    "storage-unavailable": (503, "The artifact store cannot be written"),
    "database-unavailable": (503, "The database cannot be used"),
}


def problem_type(code: str) -> str:
    return PROBLEM_BASE + code


def problem_body(code: str, detail: str | None = None, status: int | None = None, **extra: Any) -> dict:
    default_status, title = PROBLEMS.get(code, (422, code.replace("-", " ").capitalize()))
    body = {"type": problem_type(code), "title": title, "status": status or default_status, "code": code}
    if detail:
        body["detail"] = detail
    body.update({k: v for k, v in extra.items() if v is not None})
    return body


def problem_from_user_error(err: UserError) -> dict:
    return problem_body(err.code, str(err))


class Problem(Exception):
    """Raise from a route to answer a problem+json."""

    def __init__(self, code: str, detail: str | None = None, status: int | None = None,
                 headers: dict[str, str] | None = None, **extra: Any) -> None:
        super().__init__(detail or code)
        self.body = problem_body(code, detail, status, **extra)
        self.headers = headers or {}

    @property
    def status(self) -> int:
        return int(self.body["status"])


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
