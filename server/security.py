"""Users and their API tokens: a prefixed random secret shown once; only its HMAC-SHA256 (keyed by the server
secret) is stored, and a presented token is found by that keyed hash and compared in constant time."""

from __future__ import annotations

import hashlib
import hmac
import re
import secrets
import unicodedata
from collections.abc import Iterable
from datetime import datetime, timedelta
from enum import StrEnum

from sqlalchemy import func, select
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


def _named(name: str):
    """User names are compared without case: `Alice` and `alice` are one user (docs/rest.md)."""
    return func.lower(models.User.name) == name.lower()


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
    """Store a new user; ValueError for a bad name or one taken in any case."""
    check_user_name(name)
    taken = session.scalar(select(models.User.name).where(_named(name)))
    if taken is not None:
        raise ValueError(f"a user named {taken!r} exists already (user names ignore case)")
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
    found = session.scalar(select(models.User).where(_named(name)))
    return found if found is not None else create_user(session, name, is_admin=is_admin)


def find_user(session: Session, name: str) -> models.User:
    user = session.scalar(select(models.User).where(_named(name)))
    if user is None:
        raise ValueError(f"no user named {name!r}; create it with `nerfslam users create {name}`")
    return user


def check_token_name(name: str) -> str:
    """A token's name: 1..100 characters, none of them a control or format character (a name is printed to
    terminals and pages; an escape sequence or a direction override there would rewrite what is shown)."""
    label = name.strip()
    if not label or len(label) > 100:
        raise ValueError("a token's name is 1..100 characters")
    bad = next((c for c in label if unicodedata.category(c)[0] == "C"), None)
    if bad is not None:
        raise ValueError(
            f"a token's name may not hold control characters (it holds U+{ord(bad):04X}); use printable text"
        )
    return label


class TokenRefused(ValueError):
    """A token its parent may not mint (server.security.create_token); `field` is the request field at fault."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field


def create_token(
    session: Session,
    secret_key: bytes,
    user: models.User,
    name: str | None = None,
    scopes: Iterable[Scope | str] = (Scope.SUBMIT,),
    expires_at: datetime | None = None,
    parent: models.ApiToken | None = None,
) -> tuple[models.ApiToken, str]:
    """Store a new token of `user`; returns the row and the secret (the only time the secret exists in clear).
    ValueError for an unknown scope, the admin scope for a non-admin user, an expiry in the past or a bad name.

    `parent`: the token that asks, where it is not an admin's (an admin, like the operator, mints tokens that
    stand alone and may live long). The child then holds no scope the parent lacks (TokenRefused on `scopes`),
    expires no later than the parent (no expiry asked: the parent's; a later one: TokenRefused on
    `expires_in_days`) and is revoked with it (revoke_token)."""
    wanted = [Scope(s) for s in dict.fromkeys(scopes)] if scopes else []
    if not wanted:
        raise ValueError(f"a token needs a scope: {', '.join(Scope)}")
    if Scope.ADMIN in wanted and not user.is_admin:
        raise ValueError(f"user {user.name!r} is not an admin, so a token of theirs cannot have the admin scope")
    if expires_at is not None and expires_at <= utcnow():
        raise ValueError("a token's expiry must lie in the future")
    label = check_token_name(name or user.name)
    if parent is not None:
        wider = [str(s) for s in wanted if str(s) not in parent.scopes]
        if wider:
            raise TokenRefused(
                "scopes", f"token {parent.id} lacks {', '.join(wider)}; a token mints only scopes it holds"
            )
        if parent.expires_at is not None:
            if expires_at is None:
                expires_at = parent.expires_at
            elif expires_at > parent.expires_at:
                raise TokenRefused(
                    "expires_in_days",
                    f"token {parent.id} expires at {parent.expires_at:%Y-%m-%d %H:%M} UTC and a token it mints may "
                    "not outlive it; ask for fewer days or leave expires_in_days out",
                )
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = models.ApiToken(
        user=user,
        name=label,
        prefix=token[:12],
        token_hash=hash_token(secret_key, token),
        scopes=[str(s) for s in wanted],
        expires_at=expires_at,
        parent_id=None if parent is None else parent.id,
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
    """Revoke a token and every token minted from it, down the chain (a second revoke keeps the first time).
    `actor` None: the operator's CLI. LookupError when there is no such token or it is not the actor's (a user
    cannot tell another's token ids from unknown ones)."""
    row = session.get(models.ApiToken, token_id)
    if row is None or (actor is not None and not may_manage(actor, row)):
        raise LookupError(f"no token {token_id}" + ("" if actor is None else " of yours"))
    now = utcnow()
    row.revoked_at = row.revoked_at or now
    parents = [row.id]
    while parents:
        children = session.scalars(select(models.ApiToken).where(models.ApiToken.parent_id.in_(parents))).all()
        for child in children:
            child.revoked_at = child.revoked_at or now
        parents = [c.id for c in children]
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
