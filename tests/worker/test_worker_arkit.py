"""The animate job's ``arkit`` output: three artifacts (JSON weights, Live Link Face CSV, GLB), no broker."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from types import SimpleNamespace

import pytest

from psfa.export.synthetic import jaw_open, syllable_openings
from psfa.settings import Settings
from psfa.topology import get_topology
from service.registry.db import Registry
from service.registry.models import Job, Tenant
from service.schemas.jobs import JobEnvelope
from service.storage.local import LocalStorage
from worker.animate import _export
from worker.context import WorkerContext


@pytest.fixture()
def ctx(tmp_path) -> WorkerContext:
    settings = Settings(data_dir=tmp_path)
    reg = Registry(settings.resolved_database_url)
    reg.upgrade()
    with reg.session() as s:
        s.add(Tenant(id="t", name="t"))
    yield WorkerContext(settings, reg, LocalStorage(tmp_path / "artifacts"))
    reg.dispose()


def test_arkit_output_registers_three_artifacts(ctx, tmp_path) -> None:
    from psfa.export.animation import Animation

    topo = get_topology()
    anim = Animation.from_topology(jaw_open(topo, syllable_openings(30, max_mm=10.0)), topo)
    job = Job(id="job_x", tenant_id="t", kind="animate", input={"outputs": ["arkit"]})
    run = SimpleNamespace(ctx=ctx, job=job, progress=lambda *a: None)
    work = tmp_path / "work"
    work.mkdir()
    arts = _export(run, anim, "arkit", work, 0, 1)
    assert [a.meta["format"] for a in arts] == ["arkit", "arkit-csv", "arkit-glb"]
    assert all(a.storage_key.startswith("tenants/t/jobs/job_x/outputs/art_") for a in arts)
    assert [a.content_type for a in arts] == ["application/json", "text/csv", "model/gltf-binary"]
    assert [a.filename for a in arts] == ["animation-job_x-arkit.json", "animation-job_x-arkit.csv",
                                          "animation-job_x-arkit.glb"]
    doc = json.loads(ctx.storage.local_path(arts[0].storage_key).read_text())
    assert doc["frames"] == 30 and len(doc["names"]) == 52
    assert ctx.storage.local_path(arts[1].storage_key).read_text().startswith("Timecode,BlendShapeCount,")
    job.status, job.progress_stage, job.progress_percent = "succeeded", "done", 100.0
    job.attempts, job.created_at = 1, datetime.now(UTC)
    job.output = {"artifacts": [{"id": a.id, "format": a.meta["format"], "url": f"/v1/artifacts/{a.id}"}
                                for a in arts]}
    envelope = JobEnvelope.of(job, [])
    assert set(envelope.urls.artifacts) == {"arkit", "arkit-csv", "arkit-glb"}
