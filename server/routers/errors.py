"""The service's one error handler: every refused request gets a 4xx that says what to fix, as JSON under
/api (and for the pages' data files), as the HTML error page everywhere else."""

from __future__ import annotations

import logging
from pathlib import PurePosixPath

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from psycopg2.errors import NumericValueOutOfRange
from starlette.exceptions import HTTPException

from server.configs import ConfigInvalid
from server.errors import ServiceError
from server.routers.pages.common import render_error

log = logging.getLogger(__name__)

TITLES = {
    401: "Token needed",
    403: "Not allowed",
    404: "Not found",
    405: "Method not allowed",
    413: "Too large",
    422: "Invalid request",
    429: "Limit reached",
}


def wants_json(request: Request) -> bool:
    """The REST API and the pages' data files (plots.json, mesh.ply, config.json) answer in JSON."""
    path = request.url.path
    return path.startswith("/api/") or PurePosixPath(path).suffix != ""


def respond(request: Request, status: int, detail, message: str, headers: dict[str, str] | None = None) -> Response:
    """`detail` as JSON where the client reads JSON (wants_json), else the error page with `message`."""
    if wants_json(request):
        return JSONResponse({"detail": detail}, status_code=status, headers=headers)
    return render_error(request, status, TITLES.get(status, "Bad request"), message)


def _field_errors(exc: RequestValidationError) -> list[dict]:
    """FastAPI's 422 entries plus `field`, the dotted path of the offending key (body prefix dropped)."""
    details = []
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        details.append(
            {
                "loc": loc,
                "field": ".".join(loc[1:] if loc[:1] == ["body"] else loc) or "body",
                "msg": err["msg"],
                "type": err["type"],
            }
        )
    return details


async def _service_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, ServiceError)
    if wants_json(request):
        return JSONResponse({"detail": exc.message}, status_code=exc.status_code, headers=exc.headers)
    page = render_error(request, exc.status_code, exc.title, exc.message)
    page.headers.update(exc.headers)
    return page


async def _http_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, HTTPException)
    headers = dict(exc.headers) if exc.headers else None
    return respond(request, exc.status_code, exc.detail, str(exc.detail), headers)


async def _validation_error(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, RequestValidationError)
    details = _field_errors(exc)
    message = "; ".join(f"{d['field']}: {d['msg']}" for d in details)
    return respond(request, 422, details, message)


async def _config_invalid(request: Request, exc: Exception) -> Response:
    assert isinstance(exc, ConfigInvalid)
    return respond(request, 422, exc.details, str(exc))


OUT_OF_RANGE = (
    "a number in the request is beyond what the service stores; ids, pages and offsets are at most 2147483647"
)


async def _out_of_range(request: Request, exc: Exception) -> Response:
    """A request number past the database's integers (SQLite: 2^63, PostgreSQL INTEGER: 2^31) that a route did
    not bound itself: a 422, not a 500 (the bound route parameters of server/deps.py answer before this)."""
    log.warning("%s %s: %s", request.method, request.url.path, type(exc).__name__)
    return respond(request, 422, OUT_OF_RANGE, OUT_OF_RANGE)


def install(app: FastAPI) -> None:
    app.add_exception_handler(ServiceError, _service_error)
    app.add_exception_handler(HTTPException, _http_error)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(ConfigInvalid, _config_invalid)
    app.add_exception_handler(OverflowError, _out_of_range)  # SQLite's driver, binding a too-large int
    app.add_exception_handler(NumericValueOutOfRange, _out_of_range)  # PostgreSQL: integer out of range
