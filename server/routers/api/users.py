"""Users and tokens: an admin creates users and sets their limits; everyone lists, creates and revokes their
own tokens (an admin: anyone's). Secrets are shown once, in the response that creates them."""

from __future__ import annotations

from datetime import timedelta
from typing import Annotated

from fastapi import APIRouter, Path
from sqlalchemy import func, select

from server import models, security
from server.configs import ConfigInvalid
from server.db import utcnow
from server.deps import ID_MAX, AdminDep, ServicesDep, SessionDep, TokenDep, WriteSessionDep
from server.errors import Conflict, Forbidden, NotFound
from server.schemas import TokenCreate, TokenOut, UserCreate, UserLimits, UserOut

router = APIRouter(tags=["users"])
UserId = Annotated[int, Path(ge=1, le=ID_MAX, description="a user's id")]
TokenId = Annotated[int, Path(ge=1, le=ID_MAX, description="a token's id")]


def token_out(row: models.ApiToken, secret: str | None = None) -> TokenOut:
    return TokenOut(
        id=row.id,
        user=row.user.name,
        name=row.name,
        prefix=row.prefix,
        scopes=row.scopes,
        created_at=row.created_at,
        expires_at=row.expires_at,
        last_used_at=row.last_used_at,
        revoked_at=row.revoked_at,
        token=secret,
    )


@router.get("/users")
def list_users(session: SessionDep, admin: AdminDep) -> list[UserOut]:
    """Every user with their own limits (null: the server's setting). Admin tokens only."""
    users = session.scalars(select(models.User).order_by(models.User.id))
    return [UserOut.model_validate(u, from_attributes=True) for u in users]


@router.get("/users/me")
def who_am_i(svc: ServicesDep, token: TokenDep) -> UserOut:
    """The user of the calling token."""
    return UserOut.model_validate(token.user, from_attributes=True)


@router.post("/users", status_code=201)
def create_user(body: UserCreate, admin: AdminDep, s: WriteSessionDep) -> UserOut:
    """A new user (then give them a token: POST /tokens with `user`). Admin tokens only; 409 for a name taken
    in any case (`Alice` is `alice`)."""
    try:
        user = security.create_user(s, **body.model_dump())
    except ValueError as exc:
        raise Conflict(str(exc)) from None
    return UserOut.model_validate(user, from_attributes=True)


@router.patch("/users/{user_id}")
def set_limits(user_id: UserId, body: UserLimits, admin: AdminDep, s: WriteSessionDep) -> UserOut:
    """Set a user's own limits: the fields sent replace theirs (null: back to the server's setting)."""
    user = s.get(models.User, user_id)
    if user is None:
        raise NotFound(f"no user {user_id}")
    for key, value in body.model_dump(exclude_unset=True).items():
        setattr(user, key, value)
    return UserOut.model_validate(user, from_attributes=True)


@router.get("/tokens")
def list_tokens(session: SessionDep, token: TokenDep) -> list[TokenOut]:
    """Tokens without their secrets: an admin token sees every user's, any other its own user's."""
    return [token_out(t) for t in security.listed_tokens(session, token)]


@router.post("/tokens", status_code=201)
def create_token(body: TokenCreate, token: TokenDep, s: WriteSessionDep, svc: ServicesDep) -> TokenOut:
    """A new token for the caller's user, or (admin) for `user`; the secret is in this response only. The
    `admin` scope needs an admin token and an admin user. A token that is not an admin's mints tokens bound to
    it: no wider scopes (403), no later expiry (422 on `expires_in_days`; none asked: the caller's), revoked
    with it."""
    owner = s.get(models.User, token.user_id)
    if body.user is not None and body.user.lower() != token.user.name.lower():
        if not token.is_admin:
            raise Forbidden("only an admin token creates tokens for another user; leave `user` out")
        owner = s.scalar(select(models.User).where(func.lower(models.User.name) == body.user.lower()))
        if owner is None:
            raise NotFound(f"no user named {body.user!r}; create it with POST /api/v1/users")
    if "admin" in body.scopes and not token.is_admin:
        raise Forbidden("only an admin token creates tokens with the `admin` scope")
    assert owner is not None
    expires = None if body.expires_in_days is None else utcnow() + timedelta(days=body.expires_in_days)
    parent = None if token.is_admin else token
    try:
        row, secret = security.create_token(s, svc.secret_key, owner, body.name, body.scopes, expires, parent)
    except security.TokenRefused as exc:
        if exc.field == "scopes":
            raise Forbidden(str(exc)) from None
        problem = {"loc": ["body", exc.field], "field": exc.field, "msg": str(exc), "type": "value_error"}
        raise ConfigInvalid([problem]) from None
    except ValueError as exc:
        raise Conflict(str(exc)) from None
    return token_out(row, secret)


@router.delete("/tokens/{token_id}")
def revoke_token(token_id: TokenId, token: TokenDep, s: WriteSessionDep) -> TokenOut:
    """Revoke a token of the caller's user (an admin: anyone's), and the tokens minted from it; they get 401
    from then on. A revocation is not counted against the write rate."""
    try:
        return token_out(security.revoke_token(s, token_id, token))
    except LookupError as exc:
        raise NotFound(str(exc)) from None
