"""The FastAPI app factory: `create_app(settings=None)` is the only way the service is built.

It wires the REST API (server/routers/api, OpenAPI at /api/v1/openapi.json), the pages
(server/routers/pages), the error handler (server/routers/errors.py) and the body limit; the routers get
what they share from server/deps.py, so nothing imports this module back.
"""

from __future__ import annotations

import asyncio
import logging
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import JSONResponse

from server.routers import api, errors, pages
from server.services import Services, build_services
from server.settings import Settings

log = logging.getLogger(__name__)


async def _sweep_forever(services: Services) -> None:
    from worker.sweeper import sweep

    while True:
        try:
            await asyncio.to_thread(sweep, services.factory, services.settings, services.try_enqueue)
        except Exception:
            log.exception("sweep failed; retrying next period")
        await asyncio.sleep(services.settings.sweep_interval_s)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service: REST API, web pages, one error handler and the periodic sweeper."""
    services = build_services(settings or Settings())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        sweeper = asyncio.create_task(_sweep_forever(services))
        yield
        sweeper.cancel()

    app = FastAPI(
        title="nerfslam-bench",
        version="0.1.0",
        lifespan=lifespan,
        openapi_url="/api/v1/openapi.json",
        docs_url="/api/v1/docs",
        redoc_url=None,
        description="Evaluation service for neural implicit RGB-D SLAM. Reads are public; writes need "
        "`Authorization: Bearer <token>` (`nerfslam tokens create`).",
    )
    app.state.services = services
    app.add_middleware(BodyLimit, settings=services.settings)
    errors.install(app)
    app.include_router(api.router)
    pages.include_pages(app)
    return app


class BodyLimit:
    """ASGI middleware: 413 before any handler runs when a body exceeds its limit, so nothing is stored.

    A declared Content-Length is checked up front; a chunked body is buffered under the limit and replayed.
    Uploads (multipart) get NERFSLAM_MAX_UPLOAD_MB, everything else NERFSLAM_MAX_JSON_KB.
    """

    def __init__(self, app, settings: Settings) -> None:
        self.app, self.settings = app, settings

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        is_upload = headers.get(b"content-type", b"").startswith(b"multipart/")
        limit = int((self.settings.max_upload_mb * 1024 if is_upload else self.settings.max_json_kb) * 1024)
        declared = headers.get(b"content-length")
        if declared is not None:
            if not declared.isdigit() or int(declared) > limit:
                return await _too_large(limit)(scope, receive, send)
            return await self.app(scope, receive, send)
        chunks, size, more = [], 0, True
        while more:
            message = await receive()
            if message["type"] != "http.request":
                return
            chunks.append(message.get("body", b""))
            size += len(chunks[-1])
            if size > limit:
                return await _too_large(limit)(scope, receive, send)
            more = message.get("more_body", False)
        replayed = False

        async def replay():
            nonlocal replayed
            if replayed:
                return await receive()
            replayed = True
            return {"type": "http.request", "body": b"".join(chunks), "more_body": False}

        await self.app(scope, replay, send)


def _too_large(limit: int) -> JSONResponse:
    return JSONResponse(
        status_code=413,
        content={
            "detail": f"request body larger than {limit} bytes; "
            "raise NERFSLAM_MAX_UPLOAD_MB / NERFSLAM_MAX_JSON_KB on the server or send less"
        },
    )
