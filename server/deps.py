"""The routers' shared dependencies: the services, a read session, the token checks, paging and ids.

Routers import these (never server.app), so the app imports its routers and nothing imports back.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Path, Query, Request
from sqlalchemy.orm import Session

from server import models
from server.db import session_scope
from server.security import verify_token
from server.services import Services


def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def read_session(svc: ServicesDep) -> Iterator[Session]:
    """One transaction for a handler that only reads (writes open their own, to enqueue after the commit)."""
    with session_scope(svc.factory) as session:
        yield session


SessionDep = Annotated[Session, Depends(read_session)]


NEEDS_TOKEN = (
    "this endpoint needs `Authorization: Bearer <token>`; create one with `nerfslam tokens create --name NAME`"
)


def require_token(svc: ServicesDep, authorization: Annotated[str | None, Header()] = None) -> models.ApiToken:
    """The caller's live token, else 401."""
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token:
        raise HTTPException(401, NEEDS_TOKEN, headers={"WWW-Authenticate": "Bearer"})
    with session_scope(svc.factory) as s:
        row = verify_token(s, svc.secret_key, token.strip())
    if row is None:
        raise HTTPException(401, "unknown or revoked token", headers={"WWW-Authenticate": "Bearer"})
    return row


def require_admin(token: Annotated[models.ApiToken, Depends(require_token)]) -> models.ApiToken:
    if not token.is_admin:
        raise HTTPException(403, "this endpoint needs an admin token (`nerfslam tokens create --admin`)")
    return token


TokenDep = Annotated[models.ApiToken, Depends(require_token)]
AdminDep = Annotated[models.ApiToken, Depends(require_admin)]
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=200)]

# ids are 32-bit INTEGER columns on PostgreSQL; bounding them (and offsets) here turns 2^63 into a 422, not a 500
ID_MAX = 2**31 - 1
RunId = Annotated[int, Path(ge=1, le=ID_MAX, description="a run's id")]
PageNumber = Annotated[int, Query(ge=1, le=1_000_000, description="1 for the first page")]
Limit = Annotated[int, Query(ge=1, le=500)]
Offset = Annotated[int, Query(ge=0, le=ID_MAX)]
