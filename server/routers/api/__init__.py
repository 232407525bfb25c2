"""The REST API under /api/v1, one module per resource. Reads are public; writes need a bearer token."""

from __future__ import annotations

from fastapi import APIRouter

from server.routers.api import artifacts, datasets, external, leaderboards, runs, scenarios, users

router = APIRouter(prefix="/api/v1")
for module in (scenarios, datasets, runs, external, artifacts, leaderboards, users):
    router.include_router(module.router)
