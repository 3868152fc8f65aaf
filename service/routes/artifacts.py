"""``GET /v1/artifacts/{id}``: authenticated downloads with HTTP range requests (MP4 seeking)."""

from __future__ import annotations

import re

from fastapi import APIRouter, Depends, Request
from fastapi.responses import StreamingResponse

from service.auth import Principal, require
from service.deps import get_registry, get_storage
from service.domain.problems import Problem
from service.registry.models import Artifact
from service.routes.common import scoped_get
from service.schemas.common import PROBLEM_RESPONSES, ArtifactOut

router = APIRouter(prefix="/v1/artifacts", tags=["artifacts"], responses=PROBLEM_RESPONSES)
_RANGE = re.compile(r"^bytes=(\d*)-(\d*)$")


def parse_range(header: str, size: int) -> tuple[int, int] | None:
    """One ``bytes=a-b`` / ``bytes=a-`` / ``bytes=-n`` range -> inclusive (start, end); None = whole file."""
    m = _RANGE.match(header.strip())
    if not m or (not m.group(1) and not m.group(2)):
        return None  # multi-range and odd forms: serve the whole file (allowed by RFC 9110)
    if m.group(1):
        start = int(m.group(1))
        end = min(int(m.group(2)), size - 1) if m.group(2) else size - 1
    else:
        n = int(m.group(2))
        start, end = max(0, size - n), size - 1
    if start >= size or start > end:
        raise Problem("range-not-satisfiable", f"the artifact has {size} bytes",
                      headers={"Content-Range": f"bytes */{size}"})
    return start, end


@router.get("/{artifact_id}/meta", operation_id="getArtifactMeta", response_model=ArtifactOut)
def artifact_meta(artifact_id: str, principal: Principal = Depends(require("read")),
                  registry=Depends(get_registry)) -> ArtifactOut:
    with registry.session() as s:
        return ArtifactOut.of(scoped_get(s, Artifact, artifact_id, principal, "artifact"))


@router.get("/{artifact_id}", operation_id="downloadArtifact",
            responses={200: {"content": {"application/octet-stream": {"schema": {"type": "string",
                                                                                 "format": "binary"}}},
                             "description": "The file"},
                       206: {"description": "Partial content (Range)"}, 416: PROBLEM_RESPONSES[422]})
def download_artifact(artifact_id: str, request: Request, principal: Principal = Depends(require("read")),
                      registry=Depends(get_registry), storage=Depends(get_storage)) -> StreamingResponse:
    """Download a file. Supports ``Range: bytes=a-b``; only complete artifacts are ever listed."""
    with registry.session() as s:
        art = scoped_get(s, Artifact, artifact_id, principal, "artifact")
    try:
        size = storage.size(art.storage_key)
    except FileNotFoundError:
        raise Problem("not-found", f"artifact {artifact_id} has no stored bytes") from None
    headers = {"Accept-Ranges": "bytes", "ETag": f'"{art.sha256}"',
               "Content-Disposition": f'attachment; filename="{art.filename}"'}
    rng = parse_range(request.headers["range"], size) if "range" in request.headers else None
    if rng is None:
        headers["Content-Length"] = str(size)
        return StreamingResponse(storage.iter_range(art.storage_key), media_type=art.content_type, headers=headers)
    start, end = rng
    headers["Content-Range"] = f"bytes {start}-{end}/{size}"
    headers["Content-Length"] = str(end - start + 1)
    return StreamingResponse(storage.iter_range(art.storage_key, start, end), status_code=206,
                             media_type=art.content_type, headers=headers)
