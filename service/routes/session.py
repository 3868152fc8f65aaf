"""``/v1/session``: exchange an API key for the dashboard's signed session cookie, and sign out (which
revokes the session on the server: a copy of the cookie stops working too)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, Field

from service.auth import Principal, authenticate, end_session, issue_session, lookup_key
from service.deps import get_registry, get_settings
from service.domain.problems import Problem

router = APIRouter(prefix="/v1/session", tags=["session"])


class SessionIn(BaseModel):
    api_key: str = Field(min_length=1, max_length=200)


class SessionOut(BaseModel):
    tenant_id: str
    key_id: str
    is_admin: bool
    csrf_token: str = Field(description="Send as X-CSRF-Token on unsafe requests made with the cookie")


@router.post("", operation_id="createSession", response_model=SessionOut)
def create_session(body: SessionIn, response: Response, registry=Depends(get_registry),
                   settings=Depends(get_settings)) -> SessionOut:
    """Sign in with an API key: sets the ``psfa_session`` cookie (HttpOnly, SameSite=Lax)."""
    row = lookup_key(registry, body.api_key.strip())
    if row is None:
        raise Problem("unauthorized", "the API key is not valid")
    csrf = issue_session(response, row, settings)
    return SessionOut(tenant_id=row.tenant_id, key_id=row.id, is_admin=row.is_admin, csrf_token=csrf)


@router.delete("", operation_id="deleteSession", status_code=204, response_class=Response)
def delete_session(request: Request, principal: Principal = Depends(authenticate)) -> Response:
    """Sign out: the session is revoked on the server (every copy of its cookie is refused from now on,
    by every API process) and the cookie is cleared."""
    response = Response(status_code=204)
    end_session(request, response)
    return response
