"""The short soak (service/soak.py; the 10-minute one is ``psfa bench soak``): the real service as ``make
up`` runs it under about 60 s of mixed traffic (job polling, text animations with idempotent replays,
WAV uploads, job reads) must answer no server error, lose and duplicate no job, and keep its memory
within the stated bounds."""

from __future__ import annotations

import json

import pytest

from service.soak import SoakConfig, check, run_soak

pytestmark = pytest.mark.slow

#: memory growth allowed over the short soak, after the warm-up (MiB): the API process, and the API and
#: worker processes together (measured on the 2-core machine: +2 to +13 and +5 to +15 MiB, most of it in
#: the first seconds; a leak of 1 MiB per job, ~80-360 jobs a minute, would pass these)
MAX_API_GROWTH_MIB = 48.0
MAX_TOTAL_GROWTH_MIB = 96.0


def test_short_soak_has_no_server_error_no_lost_job_and_bounded_memory(artifacts_dir) -> None:
    results = run_soak(SoakConfig(minutes=1.0, clients=3, readers=1))
    (artifacts_dir / "soak-short.json").write_text(json.dumps(results, indent=2))
    problems = check(results, MAX_API_GROWTH_MIB, MAX_TOTAL_GROWTH_MIB)
    assert not problems, (problems, {k: results[k] for k in ("requests", "jobs", "memory_before", "memory_after")},
                          results.get("service_log_tail"))
    assert results["jobs"]["jobs_posted"] >= 10 and results["requests"]["get_job"]["count"] > 50
    assert {"post_text", "post_upload", "get_job", "get_artifact"} <= set(results["requests"])
