"""The routers' shared dependencies: the services, a read session, the token checks, paging and ids.

Routers import these (never server.app), so the app imports its routers and nothing imports back.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from typing import Annotated

from fastapi import Depends, Header, Path, Query, Request
from sqlalchemy import Connection
from sqlalchemy.orm import Session

from server import models
from server.db import session_scope
from server.errors import Forbidden, Unauthorized
from server.security import NEW_TOKEN_HINT, Scope, authenticate
from server.services import Services


async def get_services(request: Request) -> Services:
    """async so that FastAPI resolves it on the event loop: a sync dependency costs every request a trip to the
    thread pool (and under load a wait for the GIL on the way there and back)."""
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def read_session(svc: ServicesDep) -> Iterator[Session]:
    """One transaction for a handler that only reads (writes open their own, to enqueue after the commit)."""
    with session_scope(svc.factory) as session:
        yield session


SessionDep = Annotated[Session, Depends(read_session)]


NEEDS_TOKEN = "this endpoint needs `Authorization: Bearer <token>`; " + NEW_TOKEN_HINT


def bearer_secret(authorization: str | None) -> str:
    """The secret of an `Authorization: Bearer` header, else Unauthorized saying what to send."""
    scheme, _, token = (authorization or "").partition(" ")
    if scheme.lower() != "bearer" or not token.strip():
        raise Unauthorized(NEEDS_TOKEN)
    return token.strip()


def authenticate_header(svc: Services, authorization: str | None) -> models.ApiToken:
    """The live token of an `Authorization: Bearer` header, else Unauthorized saying why."""
    secret = bearer_secret(authorization)
    with session_scope(svc.factory) as s:
        return authenticate(s, svc.secret_key, secret)


async def require_token(
    request: Request, svc: ServicesDep, authorization: Annotated[str | None, Header()] = None
) -> models.ApiToken:
    """The caller's live token, else 401: the one the write middleware (server/app.py) authenticated, so a
    write's token is looked up once; a read's is looked up here, off the event loop."""
    admitted = getattr(request.state, "token", None)
    if admitted is not None:
        return admitted
    return await asyncio.to_thread(authenticate_header, svc, authorization)


async def optional_token(
    request: Request, svc: ServicesDep, authorization: Annotated[str | None, Header()] = None
) -> models.ApiToken | None:
    """A reader's token where one is sent (it shows them their private runs), else None; a bad one is a 401."""
    return None if authorization is None else await require_token(request, svc, authorization)


async def require_submit(token: Annotated[models.ApiToken, Depends(require_token)]) -> models.ApiToken:
    """async (no I/O): resolved on the event loop, not in a trip to the thread pool (get_services)."""
    if Scope.SUBMIT not in token.scopes and not token.is_admin:
        raise Forbidden(f"token {token.id} lacks the `submit` scope; create one with `--scope submit`")
    return token


async def require_admin(token: Annotated[models.ApiToken, Depends(require_token)]) -> models.ApiToken:
    if not token.is_admin:
        raise Forbidden(
            "this endpoint needs an admin token: the `admin` scope on a token of an admin user "
            "(`nerfslam users create NAME --admin`, `nerfslam tokens create --user NAME --scope admin`)"
        )
    return token


async def write_session(
    svc: ServicesDep, token: Annotated[models.ApiToken, Depends(require_token)]
) -> AsyncIterator[Session]:
    """A write's one transaction, inside the API's write turn (Services.write_turn). FastAPI reads the body
    before it resolves dependencies and this one needs the token, so the turn is taken after authentication
    and after the body, and given back once the handler returned (scope "function": before the response is
    sent). The handler commits where it must act after the commit (enqueue); the rest commits here. Its
    transactions share one connection, checked out (and checked) once."""
    async with svc.write_turn():
        connection = await asyncio.to_thread(svc.engine.connect)
        session = svc.factory(bind=connection)
        try:
            yield session
            await asyncio.to_thread(session.commit)
        except BaseException:
            await asyncio.to_thread(session.rollback)
            raise
        finally:
            await asyncio.to_thread(_close, session, connection)


def _close(session: Session, connection: Connection) -> None:
    session.close()
    connection.close()


TokenDep = Annotated[models.ApiToken, Depends(require_token)]
SubmitDep = Annotated[models.ApiToken, Depends(require_submit)]
AdminDep = Annotated[models.ApiToken, Depends(require_admin)]
WriteSessionDep = Annotated[Session, Depends(write_session, scope="function")]
ViewerDep = Annotated[models.ApiToken | None, Depends(optional_token)]
IdempotencyKey = Annotated[str | None, Header(alias="Idempotency-Key", max_length=200)]

# ids are 32-bit INTEGER columns on PostgreSQL; bounding them (and offsets) here turns 2^63 into a 422, not a 500
ID_MAX = 2**31 - 1
RunId = Annotated[int, Path(ge=1, le=ID_MAX, description="a run's id")]
PageNumber = Annotated[int, Query(ge=1, le=1_000_000, description="1 for the first page")]
Limit = Annotated[int, Query(ge=1, le=500)]
Offset = Annotated[int, Query(ge=0, le=ID_MAX)]
