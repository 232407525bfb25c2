"""API tokens: a prefixed random secret shown once; only its HMAC-SHA256 (keyed by the server secret) is stored."""

from __future__ import annotations

import hashlib
import hmac
import secrets

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models
from server.db import utcnow

TOKEN_PREFIX = "nsb_"  # recognisable by secret scanners and by people


def hash_token(secret_key: bytes, token: str) -> str:
    return hmac.new(secret_key, token.encode(), hashlib.sha256).hexdigest()


def create_token(session: Session, secret_key: bytes, name: str, is_admin: bool = False) -> tuple[models.ApiToken, str]:
    """Store a new token; returns the row and the secret (the only time the secret exists in clear)."""
    if not name.strip():
        raise ValueError("a token needs a non-empty name (--name)")
    token = TOKEN_PREFIX + secrets.token_urlsafe(32)
    row = models.ApiToken(
        name=name.strip(), prefix=token[:12], token_hash=hash_token(secret_key, token), is_admin=is_admin
    )
    session.add(row)
    session.flush()
    return row, token


def verify_token(session: Session, secret_key: bytes, token: str) -> models.ApiToken | None:
    """The live token row matching `token`, or None. Lookup by keyed hash, so no timing leak on the secret."""
    if not token.startswith(TOKEN_PREFIX):
        return None
    row = session.scalar(select(models.ApiToken).where(models.ApiToken.token_hash == hash_token(secret_key, token)))
    if row is None or row.revoked_at is not None:
        return None
    row.last_used_at = utcnow()
    return row
