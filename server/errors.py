"""The service's request errors: each carries its HTTP status and a message that says what to fix.

They are raised anywhere below the routers (runs, lifecycle, the pages) and turned into a response in one
place, server/routers/errors.py: JSON under /api, the error page for the HTML routes.
"""

from __future__ import annotations


class ServiceError(Exception):
    """A request the service refuses; `title` heads the HTML error page."""

    status_code = 400
    title = "Bad request"

    def __init__(self, message: str, *, title: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        if title is not None:
            self.title = title

    @property
    def headers(self) -> dict[str, str]:
        """Response headers the refusal needs (a challenge, a retry time)."""
        return {}


class BadRequest(ServiceError):
    """A query parameter or form value the service does not understand (HTTP 400)."""


class Unauthorized(ServiceError):
    """No token, or one that is unknown, revoked or expired (HTTP 401)."""

    status_code = 401
    title = "Token needed"

    @property
    def headers(self) -> dict[str, str]:
        return {"WWW-Authenticate": "Bearer"}


class Forbidden(ServiceError):
    """The caller's token may not do this (HTTP 403)."""

    status_code = 403
    title = "Not allowed"


class NotFound(ServiceError):
    """Something the request names does not exist (HTTP 404)."""

    status_code = 404
    title = "Not found"


class Conflict(ServiceError):
    """The request contradicts the current state (HTTP 409)."""

    status_code = 409
    title = "Conflict"


class PayloadTooLarge(ServiceError):
    """An upload exceeded its limit (HTTP 413)."""

    status_code = 413
    title = "Too large"


class TooManyRequests(ServiceError):
    """A user's quota or rate limit is reached (HTTP 429); `retry_after_s` says when to try again."""

    status_code = 429
    title = "Limit reached"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = max(1, retry_after_s)

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}
