"""The FastAPI app factory: `create_app(settings=None)` is the only way the service is built.

The web pages (issue 5) plug in through `include_pages(app)` in server/routers/pages.py when that module
exists; everything else (REST under /api/v1, OpenAPI at /api/v1/openapi.json) is wired here.
"""
from __future__ import annotations

import asyncio
import importlib.util
import logging
from contextlib import asynccontextmanager
from dataclasses import dataclass, field

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import update
from sqlalchemy.orm import Session, sessionmaker

from server import models
from server.db import make_engine, make_session_factory, session_scope, utcnow
from server.scenarios import Manifest, load_manifest, sync_scenarios
from server.settings import Settings
from server.storage import ArtifactStore

log = logging.getLogger(__name__)


@dataclass
class Services:
    """What request handlers share: settings, database, manifest, artifact store, broker, board cache."""

    settings: Settings
    factory: sessionmaker[Session]
    manifest: Manifest
    store: ArtifactStore
    secret_key: bytes
    board_cache: dict = field(default_factory=dict)  # (scenario, sequence, format) -> (version, body)

    def enqueue(self, run_id: int) -> None:
        """Send a run's message to the broker (after its row committed) and note when."""
        from worker.celery_app import RUN_TASK, make_celery

        celery = self.__dict__.setdefault("_celery", make_celery(self.settings))
        celery.send_task(RUN_TASK, args=[run_id])
        with session_scope(self.factory) as s:
            s.execute(update(models.Run).where(models.Run.id == run_id).values(enqueued_at=utcnow()))

    def try_enqueue(self, run_id: int) -> None:
        """enqueue, where a broker outage is logged, not raised: the sweeper re-sends unsent runs."""
        try:
            self.enqueue(run_id)
        except Exception:
            log.exception("run %s: could not reach the broker; the sweeper will send it", run_id)


def build_services(settings: Settings) -> Services:
    settings.ensure_dirs()
    factory = make_session_factory(make_engine(settings.resolved_database_url))
    manifest = load_manifest(settings.scenarios_file)
    with session_scope(factory) as s:
        sync_scenarios(s, manifest)
    return Services(settings=settings, factory=factory, manifest=manifest, store=ArtifactStore(settings.artifact_root),
                    secret_key=settings.secret_key())


async def _sweep_forever(services: Services) -> None:
    from worker.sweeper import sweep

    while True:
        try:
            await asyncio.to_thread(sweep, services.factory, services.settings, services.try_enqueue)
        except Exception:
            log.exception("sweep failed; retrying next period")
        await asyncio.sleep(services.settings.sweep_interval_s)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service: REST API, the periodic sweeper, and the web pages where installed."""
    from server.routers import api

    services = build_services(settings or Settings())

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        sweeper = asyncio.create_task(_sweep_forever(services))
        yield
        sweeper.cancel()

    app = FastAPI(title="nerfslam-bench", version="0.1.0", lifespan=lifespan, openapi_url="/api/v1/openapi.json",
                  docs_url="/api/v1/docs", redoc_url=None,
                  description="Evaluation service for neural implicit RGB-D SLAM. Reads are public; writes need "
                              "`Authorization: Bearer <token>` (`nerfslam tokens create`).")
    app.state.services = services
    app.add_middleware(BodyLimit, settings=services.settings)
    app.add_exception_handler(RequestValidationError, _validation_error)
    for exc_type, handler in api.ERROR_HANDLERS.items():
        app.add_exception_handler(exc_type, handler)
    app.include_router(api.router)
    if importlib.util.find_spec("server.routers.pages") is not None:
        from server.routers import pages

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
    return JSONResponse(status_code=413, content={"detail": f"request body larger than {limit} bytes; "
                        "raise NERFSLAM_MAX_UPLOAD_MB / NERFSLAM_MAX_JSON_KB on the server or send less"})


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """FastAPI's 422 entries plus `field`, the dotted path of the offending key (body prefix dropped)."""
    details = []
    for err in exc.errors():
        loc = [str(p) for p in err["loc"]]
        details.append({"loc": loc, "field": ".".join(loc[1:] if loc[:1] == ["body"] else loc) or "body",
                        "msg": err["msg"], "type": err["type"]})
    return JSONResponse(status_code=422, content={"detail": details})
