"""The FastAPI app factory: `create_app(settings=None)` is the only way the service is built.

It wires the REST API (server/routers/api, OpenAPI at /api/v1/openapi.json), the pages
(server/routers/pages), the error handler (server/routers/errors.py) and the body limit; the routers get
what they share from server/deps.py, so nothing imports this module back.
"""

from __future__ import annotations

import asyncio
import logging
import re
import threading
from collections.abc import Callable
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from server import models
from server.boards.follow import Follower
from server.db import private_file
from server.openapi import build_openapi
from server.routers import api, errors, pages
from server.routers.pages.common import IMPORT_MAP_SHA256
from server.services import Services, build_services
from server.settings import Settings

log = logging.getLogger(__name__)


async def _sweep_forever(services: Services) -> None:
    from server.sweeper import sweep

    while True:
        try:
            await asyncio.to_thread(sweep, services.factory, services.settings, services.try_enqueue)
        except Exception:
            log.exception("sweep failed; retrying next period")
        await asyncio.sleep(services.settings.sweep_interval_s)


ORPHAN_AGE_S = 3600.0  # an upload batch unreferenced for an hour is left from a killed process


def _clean_orphans(services: Services) -> None:
    """Remove what a process killed mid-upload left in the artifact store (no row refers to it)."""
    from sqlalchemy import select

    from server import models
    from server.db import session_scope

    with session_scope(services.factory) as s:
        relpaths = s.scalars(select(models.SubmissionFile.relpath)).all()
    referenced = {"/".join(r.split("/")[:2]) for r in relpaths if r.startswith("uploads/")}
    removed = services.store.remove_orphans(referenced, ORPHAN_AGE_S)
    if removed:
        log.info("removed %d orphaned uploads left by an interrupted request", len(removed))


def _warm_up() -> None:
    from server.configs import warm_up

    try:
        warm_up()
    except Exception:  # the first submission then pays for it, and reports what fails
        log.exception("warming up the submission checks failed")


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service: REST API, web pages, one error handler and the periodic sweeper."""
    services = build_services(settings or Settings())
    broker = services.settings.resolved_broker_url
    if broker.startswith("sqla+sqlite:///"):  # the embedded broker: private like the database (server/db.py)
        private_file(Path(broker.removeprefix("sqla+sqlite:///")))

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        threading.Thread(target=_warm_up, name="warm-up", daemon=True).start()
        await asyncio.to_thread(_clean_orphans, services)
        sweeper = asyncio.create_task(_sweep_forever(services))
        follower = Follower(services)  # the boards this process read move as soon as the epoch does
        follower.start()
        yield
        sweeper.cancel()
        await asyncio.to_thread(follower.stop)

    app = FastAPI(
        title="nerfslam-bench",
        version="0.1.0",
        lifespan=lifespan,
        openapi_url="/api/v1/openapi.json",
        docs_url=None,  # the vendored Swagger UI: server/routers/pages/api_docs.py
        redoc_url=None,
        description="Evaluation service for neural implicit RGB-D SLAM. Reads are public (a token also shows its "
        "user's private runs); writes need `Authorization: Bearer <token>` (`nerfslam tokens create`).",
    )
    app.state.services = services
    app.openapi = lambda: build_openapi(app, PUBLIC_WRITES)  # type: ignore[method-assign]
    app.add_middleware(BodyLimit, settings=services.settings, services=services)
    errors.install(app)
    app.include_router(api.router)
    pages.include_pages(app)
    return app


# writes that need no token (everything else under /api that is not a read needs one)
PUBLIC_WRITES = frozenset({"/api/v1/runs/validate"})
UPLOAD_PATHS = frozenset({"/api/v1/external-runs"})  # the only routes that take multipart bodies
WRITE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
# revoking a token is never counted against the write rate: a leaked token must not spend the budget its owner
# needs to revoke it (docs/rest.md, "Quotas and rate limits")
REVOCATION = re.compile(r"^/api/v1/tokens/[^/]+$")


class BodyTooLarge(HTTPException):
    """Raised from the request's receive channel once the bytes read pass the route's limit."""

    def __init__(self, limit: int) -> None:
        super().__init__(
            413,
            f"request body larger than {limit} bytes; send less (the server's limits: NERFSLAM_MAX_UPLOAD_MB for "
            "external uploads, NERFSLAM_MAX_JSON_KB for everything else)",
        )


class BodyTooSlow(HTTPException):
    """Raised from the request's receive channel when the body falls behind its deadline (docs/rest.md,
    "Request bodies"): a client trickling bytes must not hold a request, and what it holds, for ever."""

    def __init__(self, received: int, grace_s: float, rate_kb_s: float) -> None:
        super().__init__(
            408,
            f"request body too slow: {received} bytes arrived in time; a body must arrive within "
            f"{grace_s:g} s plus 1 s per {rate_kb_s:g} KB (NERFSLAM_BODY_GRACE_S, NERFSLAM_MIN_BODY_RATE_KB_S); "
            "send it at once",
        )


class BodyLimit:
    """ASGI middleware: a write under /api is authenticated and counted against its user's write rate before
    any of its body is read (one database session; the token goes on to the route in `request.state.token`,
    so it is authenticated once), and its body is capped on the bytes actually received (chunked or
    under-declared bodies included) and must arrive in time, so nothing over the limit is ever held in memory
    or stored and no slow client holds a request open. Every response gets the security headers (CSP,
    nosniff, no framing, no referrer).

    /api/v1/external-runs gets NERFSLAM_MAX_UPLOAD_MB, every other route NERFSLAM_MAX_JSON_KB. A declared
    Content-Length over the limit is refused up front; past the limit mid-stream the app's read raises
    BodyTooLarge (a 413 through the error handler, before anything is stored), past the deadline BodyTooSlow
    (a 408). Writes take their turn (server.services.Services.write_turn) in the route, after this and after
    the body, around their database work only.
    """

    def __init__(self, app, settings: Settings, services: Services | None = None) -> None:
        self.app, self.settings, self.services = app, settings, services

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        path = scope["path"]
        started = False
        extra = _security_headers(path)

        async def secured_send(message) -> None:
            # every response, refusals included, carries the security headers the handler did not set
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
                own = list(message.get("headers", []))
                present = {k.lower() for k, _ in own}
                message = {**message, "headers": own + [h for h in extra if h[0] not in present]}
            await send(message)

        if b"%00" in scope.get("query_string", b"") or "\x00" in path:
            # PostgreSQL refuses NUL in text, so a NUL in a filter would be a 500 deep in the query
            message = "the URL holds a NUL byte (%00); remove it"
            refusal = errors.respond(Request(scope), 400, message, message)  # scope["app"] is set: pages render
            return await refusal(scope, receive, secured_send)
        return await self._admitted(scope, receive, secured_send, lambda: started)

    async def _admitted(self, scope, receive, send, started: Callable[[], bool]) -> None:
        """A request past the NUL check: a write is authenticated and counted where it needs a token, then the
        body is read under its limit and deadline (`started`: whether the response began, so a late 413 or 408
        cannot follow it)."""
        path, method = scope["path"], scope["method"]
        headers = dict(scope["headers"])
        needs_token = method in WRITE_METHODS and path.startswith("/api/") and path not in PUBLIC_WRITES
        if self.services is not None and needs_token:
            counted = not (method == "DELETE" and REVOCATION.match(path))
            token = await _admit_write(self.services, headers.get(b"authorization", b""), counted)
            if isinstance(token, JSONResponse):
                return await token(scope, receive, send)
            scope.setdefault("state", {})["token"] = token
        is_upload = path in UPLOAD_PATHS and headers.get(b"content-type", b"").startswith(b"multipart/")
        limit = int((self.settings.max_upload_mb * 1024 if is_upload else self.settings.max_json_kb) * 1024)
        declared = headers.get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > limit):
            return await _too_large(limit)(scope, receive, send)
        grace, rate = self.settings.body_grace_s, self.settings.min_body_rate_kb_s
        size, first, complete = 0, 0.0, False

        async def capped():
            # the body's n-th byte must arrive within grace + n / rate seconds of the first read
            nonlocal size, first, complete
            if complete:  # the body is in: what follows is the wait for a disconnect, which has no deadline
                return await receive()
            loop = asyncio.get_running_loop()
            first = first or loop.time()
            left = first + grace + size / (rate * 1024) - loop.time()
            try:
                message = await asyncio.wait_for(receive(), max(left, 0.0))
            except TimeoutError:
                raise BodyTooSlow(size, grace, rate) from None
            if message["type"] == "http.request":
                size += len(message.get("body", b""))
                complete = not message.get("more_body", False)
                if size > limit:
                    raise BodyTooLarge(limit)
            return message

        try:
            await self.app(scope, capped, send)
        except BodyTooLarge:  # read outside FastAPI's body parsing (none today): answer here if still possible
            if not started():
                await _too_large(limit)(scope, receive, send)
        except BodyTooSlow as exc:
            if not started():
                await JSONResponse({"detail": exc.detail}, status_code=408, headers={"Connection": "close"})(
                    scope, receive, send
                )


# The pages load only their own scripts, styles and data (web/static): no inline script but the import map
# (its hash: server.routers.pages.common.IMPORT_MAP), no framing.
CSP = (
    f"default-src 'self'; script-src 'self' 'sha256-{IMPORT_MAP_SHA256}'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; "
    "worker-src 'self' blob:; object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)


def _security_headers(path: str) -> list[tuple[bytes, bytes]]:
    headers = [
        (b"x-content-type-options", b"nosniff"),
        (b"referrer-policy", b"no-referrer"),
        (b"x-frame-options", b"DENY"),
        (b"content-security-policy", CSP.encode()),
    ]
    return headers


async def _admit_write(services: Services, header: bytes, counted: bool) -> models.ApiToken | JSONResponse:
    """The live token of a write, counted against its user's write rate where `counted` (server/quotas.py), in
    one database session; else the 401 for a write without a live token or the 429 of a user past their rate."""
    from server import quotas
    from server.db import session_scope
    from server.deps import bearer_secret
    from server.errors import ServiceError
    from server.security import authenticate

    def check() -> models.ApiToken:
        secret = bearer_secret(header.decode("latin-1") or None)
        with session_scope(services.factory) as s:
            token = authenticate(s, services.secret_key, secret)
            if counted:
                quotas.admit_write(s, services.settings, token.user)
            return token

    try:
        return await asyncio.to_thread(check)
    except ServiceError as exc:
        return JSONResponse({"detail": exc.message}, status_code=exc.status_code, headers=exc.headers)


def _too_large(limit: int) -> JSONResponse:
    return JSONResponse(status_code=413, content={"detail": BodyTooLarge(limit).detail})
