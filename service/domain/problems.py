"""RFC 9457 problems with stable ``type`` URIs: the catalogue of codes and the :class:`Problem` error.

The type of a problem is ``https://psfa.dev/problems/<code>``; the ``code`` is the same stable string
that :class:`psfa.errors.UserError` carries, so a job that fails in the worker reports the same type
the API would have answered at upload. The API answers problems as ``application/problem+json``
(service/problems.py); the worker stores them as a job's error.
"""

from __future__ import annotations

from typing import Any

from psfa.errors import UserError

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
    """The ``type`` URI of a code."""
    return PROBLEM_BASE + code


def problem_body(code: str, detail: str | None = None, status: int | None = None, **extra: Any) -> dict:
    """The problem document of ``code`` (its status and title from :data:`PROBLEMS`, 422 when unknown),
    with ``detail`` and the ``extra`` members that are not None."""
    default_status, title = PROBLEMS.get(code, (422, code.replace("-", " ").capitalize()))
    body = {"type": problem_type(code), "title": title, "status": status or default_status, "code": code}
    if detail:
        body["detail"] = detail
    body.update({k: v for k, v in extra.items() if v is not None})
    return body


def problem_from_user_error(err: UserError) -> dict:
    """The problem document of an error psfa raised for bad input."""
    return problem_body(err.code, str(err))


class Problem(Exception):
    """Raise from a route (or what it calls) to answer a problem+json."""

    def __init__(self, code: str, detail: str | None = None, status: int | None = None,
                 headers: dict[str, str] | None = None, **extra: Any) -> None:
        super().__init__(detail or code)
        self.body = problem_body(code, detail, status, **extra)
        self.headers = headers or {}

    @property
    def status(self) -> int:
        return int(self.body["status"])
