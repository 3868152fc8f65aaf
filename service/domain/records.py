"""Registering what the API and the workers store: one artifact row per stored file, and style versions.

Every stored file is described the same way (its key, size and checksum come from the store's answer,
so a row is written only for bytes that are complete in storage), whether the API stored an upload or a
worker stored an output or a preview; a style version gets the subject's next version number, and a
retried enrollment updates its own row instead of adding a second one.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from service.registry.models import Artifact, StyleVersion
from service.storage.base import StoredObject


def stored_artifact(artifact_id: str, tenant_id: str, stored: StoredObject, *, kind: str, filename: str,
                    content_type: str, subject_id: str | None = None, job_id: str | None = None,
                    meta: Mapping[str, Any] | None = None) -> Artifact:
    """The registry row of a file the store has just taken (``stored``: its answer to ``put_*``); not added
    to a session yet. ``kind`` is one of :attr:`Artifact.kind`'s values."""
    return Artifact(id=artifact_id, tenant_id=tenant_id, subject_id=subject_id, job_id=job_id, kind=kind,
                    filename=filename, content_type=content_type, size=stored.size, sha256=stored.sha256,
                    storage_key=stored.key, meta=dict(meta or {}))


def register_style_version(s: Session, style_id: str, *, tenant_id: str, subject_id: str, job_id: str,
                           code: Sequence[float], checkpoint_key: str, metrics: Mapping[str, Any],
                           preset: str) -> int:
    """Add style version ``style_id`` as the subject's next version (or, when an earlier attempt of the same
    job registered it already, replace its code, metrics and checkpoint); its version number."""
    existing = s.get(StyleVersion, style_id)
    if existing is not None:
        existing.code, existing.metrics, existing.checkpoint_key = list(code), dict(metrics), checkpoint_key
        return existing.version
    latest = s.scalar(select(func.max(StyleVersion.version)).where(StyleVersion.subject_id == subject_id))
    version = (latest or 0) + 1
    s.add(StyleVersion(id=style_id, tenant_id=tenant_id, subject_id=subject_id, version=version, code=list(code),
                       checkpoint_key=checkpoint_key, metrics=dict(metrics), preset=preset, job_id=job_id))
    return version
