"""The job envelope: ``id, kind, status, input, output, error, progress{stage, percent}, logs,
created_at, started_at, completed_at, urls``."""

from __future__ import annotations

import datetime as dt
from typing import TYPE_CHECKING, Any, Literal, cast

from pydantic import BaseModel, Field

from service.registry.models import Job

if TYPE_CHECKING:
    from service.poll import JobRow

JobStatusName = Literal["queued", "running", "succeeded", "failed", "canceled"]
JobKindName = Literal["enroll", "animate"]


class Progress(BaseModel):
    stage: str = Field(examples=["train"])
    percent: float = Field(ge=0, le=100)


class LogEntry(BaseModel):
    ts: dt.datetime
    level: str
    message: str


class JobUrls(BaseModel):
    self: str
    cancel: str
    logs: str
    artifacts: dict[str, str] = Field(default_factory=dict, description="Download URL per output format.")


class JobEnvelope(BaseModel):
    id: str
    kind: JobKindName
    status: JobStatusName
    input: dict[str, Any]
    output: dict[str, Any] | None = None
    error: dict[str, Any] | None = Field(default=None, description="problem+json details when failed/canceled")
    progress: Progress
    logs: list[str] = Field(default_factory=list, description="The latest log lines (all: `urls.logs`).")
    attempts: int = 0
    subject_id: str | None = None
    created_at: dt.datetime
    started_at: dt.datetime | None = None
    completed_at: dt.datetime | None = None
    urls: JobUrls

    @classmethod
    def of(cls, job: Job | JobRow, logs: list[str] | None = None) -> JobEnvelope:
        artifacts = {}
        for a in (job.output or {}).get("artifacts", []) if job.status == "succeeded" else []:
            artifacts[a["format"]] = a["url"]
        return cls(id=job.id, kind=cast(JobKindName, job.kind), status=cast(JobStatusName, job.status), input=job.input or {}, output=job.output,
                   error=job.error, progress=Progress(stage=job.progress_stage,
                                                      percent=min(100.0, max(0.0, job.progress_percent))),
                   logs=list(logs or []), attempts=job.attempts,
                   subject_id=job.subject_id, created_at=job.created_at, started_at=job.started_at,
                   completed_at=job.completed_at,
                   urls=JobUrls(self=f"/v1/jobs/{job.id}", cancel=f"/v1/jobs/{job.id}/cancel",
                                logs=f"/v1/jobs/{job.id}/logs", artifacts=artifacts))


class JobList(BaseModel):
    items: list[JobEnvelope]
    next_cursor: str | None = Field(default=None, description="Pass as `cursor` for the next page.")


class JobLogs(BaseModel):
    job_id: str
    items: list[LogEntry]
