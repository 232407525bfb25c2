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


class BadRequest(ServiceError):
    """A query parameter or form value the service does not understand (HTTP 400)."""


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
