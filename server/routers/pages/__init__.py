"""The web pages, one module per resource: home, runs (list and run page), boards, compare, the REST reference.

Everything the pages load is served by this app (no CDN): `include_pages` mounts web/static next to them;
the scripts there add live progress, plots and the mesh viewer to pages that work without them.
"""

from __future__ import annotations

from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles

from server.routers.pages import api_docs, boards, compare, figures, home, runs
from server.routers.pages.common import WEB_DIR


def include_pages(app: FastAPI) -> None:
    """Serve the pages and their static files."""
    app.mount("/static", StaticFiles(directory=WEB_DIR / "static"), name="static")
    for module in (home, runs, boards, figures, compare, api_docs):
        app.include_router(module.router)
