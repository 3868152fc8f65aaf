"""Shared schema pieces: problem details and artifacts."""

from __future__ import annotations

import datetime as dt
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from service.registry.models import Artifact


class ProblemDetails(BaseModel):
    """RFC 9457 problem details (``application/problem+json``)."""

    model_config = ConfigDict(extra="allow")
    type: str = Field(examples=["https://psfa.dev/problems/not-a-video"])
    title: str
    status: int
    code: str = Field(description="The stable last segment of `type`.")
    detail: str | None = None
    instance: str | None = None


class ArtifactOut(BaseModel):
    id: str
    kind: str
    filename: str
    content_type: str
    size: int
    sha256: str
    created_at: dt.datetime
    url: str
    subject_id: str | None = None
    job_id: str | None = None
    meta: dict[str, Any] = Field(default_factory=dict)

    @classmethod
    def of(cls, a: Artifact) -> ArtifactOut:
        return cls(id=a.id, kind=a.kind, filename=a.filename, content_type=a.content_type, size=a.size,
                   sha256=a.sha256, created_at=a.created_at, url=f"/v1/artifacts/{a.id}",
                   subject_id=a.subject_id, job_id=a.job_id, meta=a.meta or {})


PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ProblemDetails, "content": {"application/problem+json": {}}, "description": desc}
    for code, desc in {400: "Bad request", 401: "Missing or invalid API key", 403: "Forbidden",
                       404: "Not found", 422: "Invalid input"}.items()
}
