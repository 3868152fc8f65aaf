"""Property-based API testing with schemathesis: generated requests (valid and invalid) against every
operation must never give a 5xx, and every response must match the OpenAPI schema.

schemathesis' pytest plugin does not run on pytest 9 (``Function._nodeid``), so the operations are
driven through their hypothesis strategies directly.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import content_type_conformance, not_a_server_error, response_schema_conformance
from svc_api import make_api

pytestmark = pytest.mark.slow

SKIP = {"revokeApiKey", "deleteSession"}  # would sign the test key out for the operations after them
EXAMPLES = 15


@pytest.fixture(scope="module")
def live_api(tmp_path_factory):
    a = make_api(tmp_path_factory.mktemp("st"), max_upload_mb=1)
    yield a
    a.client.close()
    a.app.state.registry.dispose()


def test_no_server_errors_and_schema_conformance(live_api) -> None:
    schema = schemathesis.openapi.from_asgi("/openapi.json", live_api.app)
    operations = [r.ok() for r in schema.get_all_operations()]
    ran = []
    for op in operations:
        op_id = op.definition.raw.get("operationId")
        if op_id in SKIP:
            continue
        # readiness answers a documented 503 here on purpose: this test runs no worker
        checks = [response_schema_conformance, content_type_conformance]
        if op_id != "getReadiness":
            checks.append(not_a_server_error)

        @given(case=op.as_strategy())
        @settings(max_examples=EXAMPLES, deadline=None, database=None, suppress_health_check=list(HealthCheck))
        def run(case) -> None:
            headers = dict(case.headers or {})
            if not any(k.lower() in ("authorization", "x-api-key") for k in headers):
                headers["Authorization"] = f"Bearer {live_api.key_a}"
            case.headers = headers
            case.call_and_validate(checks=checks)  # noqa: B023 - called within this iteration

        run()
        ran.append(op.label)
    assert len(ran) >= 15, ran
