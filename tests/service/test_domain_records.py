"""What the API and the workers register (service/domain/records.py): an artifact row carries the store's own
answer for the bytes it describes, and style versions number per subject, a retried enrollment replacing
its own row instead of adding a version."""

from __future__ import annotations

import hashlib

from sqlalchemy import select

from service.domain.records import register_style_version, stored_artifact
from service.registry.db import Registry
from service.registry.models import Artifact, StyleVersion, Subject, Tenant
from service.storage.local import LocalStorage


def test_an_artifact_row_describes_the_stored_bytes(tmp_path) -> None:
    src = tmp_path / "clip.wav"
    src.write_bytes(b"RIFF" + bytes(range(256)) * 4)
    stored = LocalStorage(tmp_path / "store").put_file("t/ten_1/jobs/job_1/in/art_1.wav", src)
    row = stored_artifact("art_1", "ten_1", stored, kind="upload-audio", filename="art_1.wav",
                          content_type="audio/wav", job_id="job_1", meta={"duration_s": 1.0})
    assert (row.id, row.tenant_id, row.subject_id, row.job_id, row.kind) == ("art_1", "ten_1", None, "job_1", "upload-audio")
    assert row.storage_key == "t/ten_1/jobs/job_1/in/art_1.wav"
    assert (row.size, row.sha256) == (src.stat().st_size, hashlib.sha256(src.read_bytes()).hexdigest())
    assert row.meta == {"duration_s": 1.0}


def test_style_versions_number_per_subject_and_a_retry_replaces_its_own(tmp_path) -> None:
    reg = Registry(f"sqlite:///{tmp_path / 'r.db'}")
    reg.upgrade()
    with reg.session() as s:
        s.add(Tenant(id="ten_1", name="t"))
        s.flush()
        s.add_all([Subject(id="sub_a", tenant_id="ten_1", name="a"), Subject(id="sub_b", tenant_id="ten_1", name="b")])
    args = {"tenant_id": "ten_1", "metrics": {"steps": 100}, "preset": "fast"}
    with reg.session() as s:
        v1 = register_style_version(s, "sty_1", subject_id="sub_a", job_id="job_1", code=[0.1, 0.2],
                                    checkpoint_key="k1", **args)
    with reg.session() as s:
        v2 = register_style_version(s, "sty_2", subject_id="sub_a", job_id="job_2", code=[0.3, 0.4],
                                    checkpoint_key="k2", **args)
        other = register_style_version(s, "sty_3", subject_id="sub_b", job_id="job_3", code=[0.0, 0.0],
                                       checkpoint_key="k3", **args)
    with reg.session() as s:  # job_2's second attempt finishes: same row, new code and checkpoint
        again = register_style_version(s, "sty_2", subject_id="sub_a", job_id="job_2", code=[0.5, 0.6],
                                       checkpoint_key="k2b", tenant_id="ten_1", metrics={"steps": 90}, preset="fast")
    assert (v1, v2, other, again) == (1, 2, 1, 2)
    with reg.session() as s:
        rows = {r.id: r for r in s.scalars(select(StyleVersion))}
        assert sorted(rows) == ["sty_1", "sty_2", "sty_3"]
        assert (rows["sty_2"].code, rows["sty_2"].checkpoint_key, rows["sty_2"].metrics) == ([0.5, 0.6], "k2b", {"steps": 90})
        assert (rows["sty_1"].code, rows["sty_1"].job_id, rows["sty_1"].preset) == ([0.1, 0.2], "job_1", "fast")
        assert s.scalars(select(Artifact)).all() == []
    reg.dispose()
