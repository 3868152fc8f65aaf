"""The storage key layouts (service/domain/keys.py) are part of the stored data: pinned byte for byte."""

from __future__ import annotations

from service.domain import keys


def test_subject_layouts() -> None:
    assert keys.subject_prefix("ten_1", "sub_2") == "tenants/ten_1/subjects/sub_2"
    assert keys.subject_upload_key("ten_1", "sub_2", "art_3", ".mp4") == "tenants/ten_1/subjects/sub_2/uploads/art_3.mp4"
    assert keys.recording_prefix("ten_1", "sub_2", "job_4") == "tenants/ten_1/subjects/sub_2/recordings/job_4"
    assert keys.style_checkpoint_prefix("ten_1", "sub_2", "sty_5") == \
        "tenants/ten_1/subjects/sub_2/styles/sty_5/checkpoint"
    assert keys.preview_key("ten_1", "sub_2", "art_6") == "tenants/ten_1/subjects/sub_2/previews/art_6.mp4"


def test_job_layouts() -> None:
    assert keys.job_prefix("ten_1", "job_2") == "tenants/ten_1/jobs/job_2"
    assert keys.job_input_key("ten_1", "job_2", "art_3", ".wav") == "tenants/ten_1/jobs/job_2/input/art_3.wav"
    assert keys.job_outputs_prefix("ten_1", "job_2") == "tenants/ten_1/jobs/job_2/outputs"
    assert keys.job_output_key("ten_1", "job_2", "art_3", ".npz") == "tenants/ten_1/jobs/job_2/outputs/art_3.npz"


def test_everything_of_a_subject_or_job_lies_under_its_prefix() -> None:
    """Deleting a subject or discarding a job removes its prefix: every key must lie under it."""
    sub = keys.subject_prefix("t", "s") + "/"
    assert all(k.startswith(sub) for k in (keys.subject_upload_key("t", "s", "a", ".mp4"),
                                           keys.recording_prefix("t", "s", "j"),
                                           keys.style_checkpoint_prefix("t", "s", "v"),
                                           keys.preview_key("t", "s", "a")))
    job = keys.job_prefix("t", "j") + "/"
    assert all(k.startswith(job) for k in (keys.job_input_key("t", "j", "a", ".wav"),
                                           keys.job_outputs_prefix("t", "j"),
                                           keys.job_output_key("t", "j", "a", ".npz")))
