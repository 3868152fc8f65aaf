"""Subjects (enrolled people) and their style versions."""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal, cast

from pydantic import BaseModel, Field

from service.registry.models import StyleVersion, Subject
from service.schemas.jobs import JobEnvelope

Preset = Literal["fast", "paper", "tiny"]
SubjectStatusName = Literal["enrolling", "ready", "failed"]


class StyleVersionOut(BaseModel):
    id: str
    version: int
    preset: str
    metrics: dict[str, Any]
    code_dim: int
    created_at: dt.datetime
    job_id: str | None = None
    preview_url: str | None = Field(default=None, description="MP4 of this style speaking a reference sentence")

    @classmethod
    def of(cls, v: StyleVersion) -> StyleVersionOut:
        return cls(id=v.id, version=v.version, preset=v.preset, metrics=v.metrics or {}, code_dim=len(v.code or []),
                   created_at=v.created_at, job_id=v.job_id,
                   preview_url=f"/v1/artifacts/{v.preview_artifact_id}" if v.preview_artifact_id else None)


class SubjectOut(BaseModel):
    id: str
    name: str
    status: SubjectStatusName
    preset: str
    quality: dict[str, Any]
    error: dict[str, Any] | None = None
    current_style_version_id: str | None = None
    style_versions: list[StyleVersionOut] = Field(default_factory=list)
    created_at: dt.datetime
    updated_at: dt.datetime

    @classmethod
    def of(cls, s: Subject, versions: list[StyleVersion] | None = None) -> SubjectOut:
        return cls(id=s.id, name=s.name, status=cast(SubjectStatusName, s.status), preset=s.preset, quality=s.quality or {}, error=s.error,
                   current_style_version_id=s.current_style_version_id,
                   style_versions=[StyleVersionOut.of(v) for v in versions or []],
                   created_at=s.created_at, updated_at=s.updated_at)


class SubjectCreated(BaseModel):
    subject: SubjectOut
    job: JobEnvelope


class SubjectList(BaseModel):
    items: list[SubjectOut]
    next_cursor: str | None = None
