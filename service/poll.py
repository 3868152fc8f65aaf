"""Cheap job polls: ``GET /v1/jobs/{id}`` at a millisecond or less.

A job's *version* is what its envelope is made of that changes: ``updated_at`` (bumped by every write to
the row: the model's ``onupdate``, or set by the state machine's UPDATEs), the state columns and the id
of its latest log line (log lines are only appended). The ``ETag`` is a digest of it, so a client that
sends ``If-None-Match`` gets ``304 Not Modified`` without the envelope being rendered or its log lines
read. The row is read with one Core statement (no ORM session or identity map), the log lines with a
second one only when the envelope is sent.

:class:`PollFastPath` answers the common poll before FastAPI's routing and dependency solving: a GET of
``/v1/jobs/{id}`` with an API key this process validated within ``PSFA_AUTH_CACHE_S`` (the
:class:`service.auth.KeyCache`), with the read scope, for a job of the key's tenant (admins: any).
Every other request, and any error, goes on to the FastAPI route, which answers the same bytes for the
same request (``tests/service/test_api_poll.py`` compares them) and every 401, 403 and 404 itself.
With SQLite the read runs on the event loop (a WAL read in this process takes ~0.1 ms and never waits
for writers); with a database over the network it runs in the thread pool.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import logging
import re
from dataclasses import dataclass
from typing import TypeGuard

from fastapi.security.utils import get_authorization_scheme_param
from sqlalchemy import bindparam, func, select
from sqlalchemy.engine import Connection, Engine
from starlette.concurrency import run_in_threadpool
from starlette.types import ASGIApp, Receive, Scope, Send

from service.auth import KeyCache, Principal, hash_key
from service.domain.envelopes import ENVELOPE_LOG_LINES
from service.registry.db import Registry
from service.registry.models import Job, JobLog
from service.schemas.jobs import JobEnvelope

log = logging.getLogger(__name__)

#: the longest job id looked up (ids are 30 characters; longer ones are 404 without a query)
MAX_ID_LENGTH = 40

_VIEW_COLUMNS = (Job.id, Job.tenant_id, Job.kind, Job.status, Job.input, Job.output, Job.error,
                 Job.progress_stage, Job.progress_percent, Job.attempts, Job.subject_id, Job.created_at,
                 Job.started_at, Job.completed_at, Job.updated_at)
_LAST_LOG = select(func.max(JobLog.id)).where(JobLog.job_id == Job.id).scalar_subquery().label("last_log_id")
#: the envelope's columns and the id of the latest log line, by primary key (built once: SQL, not state)
JOB_QUERY = select(*_VIEW_COLUMNS, _LAST_LOG).where(Job.id == bindparam("job_id"))
#: the latest log messages, newest first (the ``job_logs.job_id`` index)
LINES_QUERY = (select(JobLog.message).where(JobLog.job_id == bindparam("job_id")).order_by(JobLog.id.desc())
               .limit(bindparam("lines")))
_JOB_PATH = re.compile(r"/v1/jobs/([^/]+)")


@dataclass(frozen=True)
class JobRow:
    """What the envelope and the entity tag are made of (one row of :data:`JOB_QUERY`)."""

    id: str
    tenant_id: str
    kind: str
    status: str
    input: dict | None
    output: dict | None
    error: dict | None
    progress_stage: str
    progress_percent: float
    attempts: int
    subject_id: str | None
    created_at: dt.datetime
    started_at: dt.datetime | None
    completed_at: dt.datetime | None
    updated_at: dt.datetime | None
    last_log_id: int | None


def read_job(conn: Connection, job_id: str) -> JobRow | None:
    """The job's :class:`JobRow` through SQLAlchemy Core, or None (ids longer than 40: None, no query)."""
    if len(job_id) > MAX_ID_LENGTH:
        return None
    row = conn.execute(JOB_QUERY, {"job_id": job_id}).first()
    return JobRow(*row) if row is not None else None


def log_lines(conn: Connection, job_id: str, limit: int = ENVELOPE_LOG_LINES) -> list[str]:
    """The job's latest ``limit`` log messages, oldest first."""
    rows = conn.execute(LINES_QUERY, {"job_id": job_id, "lines": limit}).scalars().all()
    return list(reversed(rows))


class _RawQuery:
    """A SELECT compiled once for ``engine``'s dialect and run on a pooled DBAPI cursor, its values
    converted by the columns' own result processors (what a Core execution does, without building,
    caching and adapting the statement on every call)."""

    def __init__(self, engine: Engine, statement) -> None:
        dialect = engine.dialect
        compiled = statement.compile(dialect=dialect)
        self.sql = str(compiled)
        self.defaults = compiled.construct_params({n: None for n, b in compiled.binds.items() if b.required})
        self.order = compiled.positiontup if compiled.positional else None
        self.dialect = dialect
        self.types = [c.type.dialect_impl(dialect) for c in statement.selected_columns]
        self.processors: list | None = None  # from the first result's column type codes (PostgreSQL's)

    def run(self, cursor, **values) -> list[tuple]:
        params = {**self.defaults, **values}
        cursor.execute(self.sql, tuple(params[k] for k in self.order) if self.order is not None else params)
        processors = self.processors
        if processors is None:
            processors = self.processors = [t.result_processor(self.dialect, d[1])
                                            for t, d in zip(self.types, cursor.description)]
        return [tuple(v if p is None or v is None else p(v) for p, v in zip(processors, row))
                for row in cursor.fetchall()]


class JobReader:
    """:func:`read_job` and :func:`log_lines` on a raw pooled connection: ~5x cheaper in CPU than Core.
    DBAPI errors are the driver's own (the fast path hands such a request to the route)."""

    def __init__(self, engine: Engine) -> None:
        self.engine = engine
        self._job = _RawQuery(engine, JOB_QUERY)
        self._lines = _RawQuery(engine, LINES_QUERY)

    def read(self, job_id: str, principal: Principal, if_none_match: str | None):
        """(row, lines, tag): lines None when the answer is 304; None when the job is not visible."""
        if len(job_id) > MAX_ID_LENGTH:
            return None
        conn = self.engine.raw_connection()
        try:
            cursor = conn.cursor()
            rows = self._job.run(cursor, job_id=job_id)
            row = JobRow(*rows[0]) if rows else None
            if not visible(row, principal):
                return None
            tag = etag(row)
            if not_modified(if_none_match, tag):
                return row, None, tag
            lines = [r[0] for r in reversed(self._lines.run(cursor, job_id=job_id, lines=ENVELOPE_LOG_LINES))]
            cursor.close()
            return row, lines, tag
        finally:
            conn.close()  # back to the pool (rolled back)


def visible(row: JobRow | None, principal: Principal) -> TypeGuard[JobRow]:
    """Whether ``principal`` may see the job (its tenant's, or any for admins)."""
    return row is not None and (principal.is_admin or row.tenant_id == principal.tenant_id)


def etag(row: JobRow) -> str:
    """The strong entity tag of the job's envelope (see the module docstring)."""
    version = (f"{row.updated_at.isoformat() if row.updated_at else ''}|{row.last_log_id}|{row.status}|"
               f"{row.progress_stage}|{row.progress_percent!r}|{row.attempts}")
    return '"' + hashlib.blake2b(version.encode(), digest_size=12).hexdigest() + '"'


def not_modified(if_none_match: str | None, tag: str) -> bool:
    """RFC 9110 ``If-None-Match`` for a GET: ``*`` or any listed tag equal to ``tag`` by the weak
    comparison (``W/`` ignored)."""
    if not if_none_match:
        return False
    if if_none_match.strip() == "*":
        return True
    bare = tag.removeprefix("W/")
    return any(part.strip().removeprefix("W/") == bare for part in if_none_match.split(","))


def envelope_json(row: JobRow, lines: list[str]) -> bytes:
    """The envelope as FastAPI sends it for ``response_model=JobEnvelope`` (pydantic's JSON)."""
    return JobEnvelope.of(row, lines).model_dump_json().encode()


class PollFastPath:
    """Answer cached-key polls of ``GET /v1/jobs/{id}`` before routing (see the module docstring)."""

    def __init__(self, app: ASGIApp, registry: Registry, key_cache: KeyCache) -> None:
        self.app = app
        self.reader = JobReader(registry.engine)
        self.key_cache = key_cache
        self.inline = registry.engine.dialect.name == "sqlite"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "GET" or scope.get("root_path"):
            await self.app(scope, receive, send)
            return
        match = _JOB_PATH.fullmatch(scope["path"])
        answer = None
        if match is not None and self.key_cache.ttl_s > 0:
            request = self._request(scope)
            if request is not None:
                if self.inline:
                    answer = self._answer(match.group(1), *request)
                else:
                    answer = await run_in_threadpool(self._answer, match.group(1), *request)
        if answer is None:
            await self.app(scope, receive, send)
            return
        status, headers, body = answer
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    def _request(self, scope: Scope) -> tuple[Principal, str | None] | None:
        """(principal, If-None-Match) when the request's key is in the cache with the read scope."""
        authorization = api_key = if_none_match = None
        for key, value in scope["headers"]:
            if key == b"authorization" and authorization is None:
                authorization = value.decode("latin-1")
            elif key == b"x-api-key" and api_key is None:
                api_key = value.decode("latin-1")
            elif key == b"if-none-match" and if_none_match is None:
                if_none_match = value.decode("latin-1")
        # the credentials as service.auth.authenticate reads them (HTTPBearer, then X-API-Key)
        scheme, credentials = get_authorization_scheme_param(authorization)
        bearer = credentials if authorization and scheme and credentials and scheme.lower() == "bearer" else None
        secret = bearer or api_key
        if not secret:
            return None
        principal = self.key_cache.get(hash_key(secret.strip()))
        if principal is None or not principal.has("read"):
            return None
        return principal, if_none_match

    def _answer(self, job_id: str, principal: Principal, if_none_match: str | None):
        """(status, headers, body) for a visible job, else None (the route answers)."""
        try:
            found = self.reader.read(job_id, principal, if_none_match)
            if found is None:
                return None
            row, lines, tag = found
            if lines is None:
                return 304, [(b"etag", tag.encode())], b""
            body = envelope_json(row, lines)
        except Exception:  # the route answers the same request with the proper problem
            log.debug("poll fast path failed for %s; the route answers", job_id, exc_info=True)
            return None
        return 200, [(b"content-length", str(len(body)).encode()), (b"content-type", b"application/json"),
                     (b"etag", tag.encode())], body
