"""openapi/openapi.json is generated from the app (``make openapi``); stale or invalid fails here."""

from __future__ import annotations

import json
from pathlib import Path

from service.openapi_dump import generate, render

REPO = Path(__file__).resolve().parents[2]
CHECKED_IN = REPO / "openapi" / "openapi.json"


def test_openapi_json_is_current() -> None:
    current = render(generate())
    assert CHECKED_IN.is_file(), "run `make openapi`"
    assert CHECKED_IN.read_text() == current, "openapi/openapi.json is stale: run `make openapi` and commit it"


def test_openapi_is_valid_3_1_with_stable_operation_ids() -> None:
    spec = json.loads(CHECKED_IN.read_text())
    assert spec["openapi"].startswith("3.1")
    ops = [op for path in spec["paths"].values() for op in path.values() if isinstance(op, dict)]
    ids = [op["operationId"] for op in ops]
    assert len(ids) == len(set(ids)) and all(i[0].islower() and "_" not in i for i in ids), ids
    for want in ("createSubject", "listSubjects", "getSubject", "deleteSubject", "createAnimation", "listJobs",
                 "getJob", "cancelJob", "retryJob", "getJobLogs", "downloadArtifact", "getHealth"):
        assert want in ids
    # every $ref resolves
    refs = set()

    def walk(node):
        if isinstance(node, dict):
            if "$ref" in node:
                refs.add(node["$ref"])
            for v in node.values():
                walk(v)
        elif isinstance(node, list):
            for v in node:
                walk(v)

    walk(spec)
    for ref in refs:
        assert ref.startswith("#/components/schemas/"), ref
        assert ref.rsplit("/", 1)[1] in spec["components"]["schemas"], ref
    body = spec["paths"]["/v1/animations"]["post"]["requestBody"]["content"]
    assert {"multipart/form-data", "application/json"} <= body.keys()
