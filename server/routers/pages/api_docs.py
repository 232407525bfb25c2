"""The REST API reference at /api/v1/docs: the vendored Swagger UI (web/static/vendor/swagger-ui/) on the app's
OpenAPI document, under the same Content-Security-Policy as every page (server/app.py)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse

from server.routers.pages.common import render

router = APIRouter(include_in_schema=False)


@router.get("/api/v1/docs", response_class=HTMLResponse)
def api_docs(request: Request) -> HTMLResponse:
    """Swagger UI, started by web/static/js/api-docs.js (a script file: no inline script)."""
    return render(request, "api_docs.html", openapi_url=request.app.openapi_url)
