"""Storage keys: every layout of the artifact store in one place.

The layouts are part of the stored data (registry rows hold these keys, and whole prefixes are deleted
by them), so they must not change: tests/service/test_domain_keys.py pins each one.
"""

from __future__ import annotations


def subject_prefix(tenant_id: str, subject_id: str) -> str:
    """Everything of a subject: ``tenants/{tenant_id}/subjects/{subject_id}``."""
    return f"tenants/{tenant_id}/subjects/{subject_id}"


def subject_upload_key(tenant_id: str, subject_id: str, artifact_id: str, ext: str) -> str:
    """An enrollment video: ``tenants/{tenant_id}/subjects/{subject_id}/uploads/{artifact_id}{ext}``
    (``ext`` with its dot, e.g. ``.mp4``)."""
    return f"{subject_prefix(tenant_id, subject_id)}/uploads/{artifact_id}{ext}"


def recording_prefix(tenant_id: str, subject_id: str, job_id: str) -> str:
    """The tracking of an enroll job's video, kept so a rerun can reuse it:
    ``tenants/{tenant_id}/subjects/{subject_id}/recordings/{job_id}``."""
    return f"{subject_prefix(tenant_id, subject_id)}/recordings/{job_id}"


def style_checkpoint_prefix(tenant_id: str, subject_id: str, style_version_id: str) -> str:
    """A style version's fine-tuned checkpoint (a folder):
    ``tenants/{tenant_id}/subjects/{subject_id}/styles/{style_version_id}/checkpoint``."""
    return f"{subject_prefix(tenant_id, subject_id)}/styles/{style_version_id}/checkpoint"


def preview_key(tenant_id: str, subject_id: str, artifact_id: str) -> str:
    """A style version's preview video:
    ``tenants/{tenant_id}/subjects/{subject_id}/previews/{artifact_id}.mp4``."""
    return f"{subject_prefix(tenant_id, subject_id)}/previews/{artifact_id}.mp4"


def job_prefix(tenant_id: str, job_id: str) -> str:
    """Everything of a job (its input and outputs): ``tenants/{tenant_id}/jobs/{job_id}``."""
    return f"tenants/{tenant_id}/jobs/{job_id}"


def job_input_key(tenant_id: str, job_id: str, artifact_id: str, ext: str) -> str:
    """A job's uploaded input (an animate job's audio):
    ``tenants/{tenant_id}/jobs/{job_id}/input/{artifact_id}{ext}`` (``ext`` with its dot)."""
    return f"{job_prefix(tenant_id, job_id)}/input/{artifact_id}{ext}"


def job_outputs_prefix(tenant_id: str, job_id: str) -> str:
    """A job's results (exports, renders): ``tenants/{tenant_id}/jobs/{job_id}/outputs``."""
    return f"{job_prefix(tenant_id, job_id)}/outputs"


def job_output_key(tenant_id: str, job_id: str, artifact_id: str, ext: str) -> str:
    """One result file of a job: ``tenants/{tenant_id}/jobs/{job_id}/outputs/{artifact_id}{ext}``
    (``ext`` with its dot)."""
    return f"{job_outputs_prefix(tenant_id, job_id)}/{artifact_id}{ext}"
