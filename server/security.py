"""Users and their API tokens: a prefixed random secret shown once; only its HMAC-SHA256 (keyed by the server
secret) is stored, and a presented token is found by that keyed hash and compared in constant time."""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
from collections.abc import Iterable
from datetime import datetime, timedelta
from enum import StrEnum

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models
from server.db import utcnow
from server.errors import Unauthorized

TOKEN_PREFIX = "nsb_"  # recognisable by secret scanners and by people
USER_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._@-]{0,99}$")
NEW_TOKEN_HINT = "an admin creates one with `nerfslam tokens create --user NAME`"


class Scope(StrEnum):
    """What a token may do: `submit` writes its user's own runs; `admin` (of an admin user) anything."""

    SUBMIT = "submit"
    ADMIN = "admin"


def hash_token(secret_key: bytes, token: str) -> str:
    return hmac.new(secret_key, token.encode(), hashlib.sha256).hexdigest()


def check_user_name(name: str) -> str:
    if not USER_NAME.match(name):
        raise ValueError(
            f"user name {name[:100]!r}: 1..100 letters, digits, '.', '_', '@' or '-', starting with a letter or digit"
        )
    return name


def create_user(
    session: Session,
    name: str,
    *,
    email: str | None = None,
    is_admin: bool = False,
    max_active_runs: int | None = None,
    max_runs_per_day: int | None = None,
    max_writes_per_minute: int | None = None,
) -> models.User:
    """Store a new user; ValueError for a bad or taken name."""
    check_user_name(name)
    if session.scalar(select(models.User.id).where(models.User.name == name)) is not None:
        raise ValueError(f"a user named {name!r} exists already")
    user = models.User(
        name=name,
        email=email,
        is_admin=is_admin,
        max_active_runs=max_active_runs,
        max_runs_per_day=max_runs_per_day,
        max_writes_per_minute=max_writes_per_minute,
    )
    session.add(user)
    session.flush()
    return user


def ensure_user(session: Session, name: str, is_admin: bool = False) -> models.User:
    """The user named `name`, created (with `is_admin`) when there is none: for the demo and scripted set-ups."""
    found = session.scalar(select(models.User).where(models.User.name == name))
    return found if found is not None else create_user(session, name, is_admin=is_admin)


def find_user(session: Session, name: str) -> models.User:
    user = session.scalar(select(models.User).where(models.User.name == name))
    if user is None:
        raise ValueError(f"no user named {name!r}; create it with `nerfslam users create {name}`")
    return user


def create_token(
    session: Session,
    secret_key: bytes,
    user: models.User,
    name: str | None = None,
    scopes: Iterable[Scope | str] = (Scope.SUBMIT,),
    expires_at: datetime | None = None,
) -> tuple[models.ApiToken, str]:
    """Store a new token of `user`; returns the row and the secret (the only time the secret exists in clear).
    ValueError for an unknown scope, the admin scope for a non-admin user, or an expiry in the past."""
    wanted = [Scope(s) for s in dict.fromkeys(scopes)] if scopes else []
    if not wanted:
        raise ValueError(f"a token needs a scope: {', '.join(Scope)}")
    if Scope.ADMIN in wanted and not user.is_admin:
        raise ValueError(f"user {user.name!r} is not an admin, so a token of theirs cannot have the admin scope")
    if expires_at is not None and expires_at <= utcnow():
        raise ValueError("a token's expiry must lie in the future")
    label = (name or user.name).strip()
    if not label or len(label) > 100:
        raise ValueError("a token's name is 1..100 characters")
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = models.ApiToken(
        user=user,
        name=label,
        prefix=token[:12],
        token_hash=hash_token(secret_key, token),
        scopes=[str(s) for s in wanted],
        expires_at=expires_at,
    )
    session.add(row)
    session.flush()
    return row, token


# last_used_at is kept to the minute: a token sending many requests a minute writes its row once, not per request
LAST_USED_RESOLUTION = timedelta(minutes=1)


def authenticate(session: Session, secret_key: bytes, token: str) -> models.ApiToken:
    """The live token row matching `token` (its last use noted), else Unauthorized saying why: unknown, revoked
    or expired. Found by its keyed hash, then compared in constant time, so timing leaks nothing of the secret."""
    digest = hash_token(secret_key, token)
    row = session.scalar(select(models.ApiToken).where(models.ApiToken.token_hash == digest))
    if not token.startswith(TOKEN_PREFIX) or row is None or not hmac.compare_digest(row.token_hash, digest):
        raise Unauthorized(f"unknown token: check that it was copied whole; {NEW_TOKEN_HINT}")
    now = utcnow()
    if row.revoked_at is not None:
        raise Unauthorized(
            f"token {row.id} ({row.prefix}...) was revoked at {row.revoked_at:%Y-%m-%d %H:%M} UTC; {NEW_TOKEN_HINT}"
        )
    if row.expires_at is not None and row.expires_at <= now:
        raise Unauthorized(
            f"token {row.id} ({row.prefix}...) expired at {row.expires_at:%Y-%m-%d %H:%M} UTC; {NEW_TOKEN_HINT}"
        )
    if row.last_used_at is None or now - row.last_used_at >= LAST_USED_RESOLUTION:
        row.last_used_at = now
    return row


def may_manage(actor: models.ApiToken, token: models.ApiToken) -> bool:
    """Whether `actor` may see or revoke `token`: its own user's tokens, or any with admin rights."""
    return actor.is_admin or token.user_id == actor.user_id


def revoke_token(session: Session, token_id: int, actor: models.ApiToken | None = None) -> models.ApiToken:
    """Revoke a token (a second revoke keeps the first time). `actor` None: the operator's CLI. LookupError when
    there is no such token or it is not the actor's (a user cannot tell another's token ids from unknown ones)."""
    row = session.get(models.ApiToken, token_id)
    if row is None or (actor is not None and not may_manage(actor, row)):
        raise LookupError(f"no token {token_id}" + ("" if actor is None else " of yours"))
    row.revoked_at = row.revoked_at or utcnow()
    return row


def listed_tokens(
    session: Session, actor: models.ApiToken | None = None, user: str | None = None
) -> list[models.ApiToken]:
    """Tokens, oldest first: all of them for the CLI or an admin, a user's own otherwise; `user` narrows to one."""
    query = select(models.ApiToken).join(models.User).order_by(models.ApiToken.id)
    if actor is not None and not actor.is_admin:
        query = query.where(models.ApiToken.user_id == actor.user_id)
    if user is not None:
        query = query.where(models.User.name == user)
    return list(session.scalars(query).unique())
