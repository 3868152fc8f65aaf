"""The enrollment the multi-process tests (chaos, scale-out) kill a worker in: a ``tiny`` enrollment of a
short clip, posted to a running service and waited on until its tracking is stored."""

from __future__ import annotations

from pathlib import Path

import httpx

from service.registry.models import TERMINAL

#: progress stages of an enroll job once its tracking is stored
AFTER_TRACKING = ("prepare", "train", "style", "register", "preview")


def enroll_until_tracked(service, clip: Path, name: str = "ted") -> tuple[str, str, dict]:
    """POST ``clip`` to ``/v1/subjects`` of ``service`` (``url``, ``headers``, ``wait_job(job_id, until,
    timeout)``), then wait until the job runs past its tracking: ``(subject id, job id, that job)``."""
    with open(clip, "rb") as f:
        r = httpx.post(service.url + "/v1/subjects", headers=service.headers, timeout=60,
                       data={"name": name, "preset": "tiny"}, files={"video": (f"{name}.mp4", f, "video/mp4")})
    assert r.status_code == 201, r.text
    subject_id, job_id = r.json()["subject"]["id"], r.json()["job"]["id"]
    at_kill = service.wait_job(job_id, until=lambda j: j["status"] in TERMINAL or (
        j["status"] == "running" and j["progress"]["stage"] in AFTER_TRACKING), timeout=180)
    assert at_kill["status"] == "running", at_kill
    return subject_id, job_id, at_kill


def job_log_messages(service, job_id: str) -> list[str]:
    """The messages of the job's log, oldest first."""
    r = httpx.get(f"{service.url}/v1/jobs/{job_id}/logs", headers=service.headers, timeout=30)
    return [e["message"] for e in r.json()["items"]]
