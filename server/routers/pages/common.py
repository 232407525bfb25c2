"""What every page shares: the templates and their filters, rendering, paging, run rows and method labels.

Every list that grows is paged on the server and every view is a plain GET with its state in the query
string, so each one is linkable and works without JavaScript.
"""

from __future__ import annotations

import base64
import hashlib
import math
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any
from urllib.parse import urlencode

from fastapi import Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates
from sqlalchemy import Select, func, select
from sqlalchemy.orm import Session

from server import models
from server.errors import BadRequest, NotFound
from server.lifecycle import ACTIVE, TERMINAL, RunStatus
from server.runs import visible_to
from server.scenarios import ScenarioSpec
from engine.labels import Labels
from server.schemas import MethodLabels, SubmissionKind
from server.services import Services

WEB_DIR = Path(__file__).resolve().parents[3] / "web"
EXTERNAL = SubmissionKind.EXTERNAL.value  # what the G and F cells of external results say
ACTIVE_FILTER = "active"  # the runs filter for queued and running runs together

templates = Jinja2Templates(directory=str(WEB_DIR / "templates"))
# the pages' import map (three.js, web/static/vendor/three/README.md): browsers read import maps only inline,
# so base.html inlines this file and the CSP allows exactly its hash (server/app.py), not inline script
IMPORT_MAP = (WEB_DIR / "static" / "vendor" / "importmap.json").read_text().strip()
IMPORT_MAP_SHA256 = base64.b64encode(hashlib.sha256(IMPORT_MAP.encode()).digest()).decode()


def format_metric(value: float | None, precision: int) -> str:
    """A metric at its display precision; '–' where there is none."""
    if value is None or not math.isfinite(float(value)):
        return "–"
    return f"{float(value):.{precision}f}"


def format_when(moment: datetime | None) -> str:
    """Stored times are naive UTC (server.db.utcnow)."""
    return "–" if moment is None else moment.strftime("%Y-%m-%d %H:%M UTC")


templates.env.filters["metric"] = format_metric
templates.env.filters["when"] = format_when
templates.env.globals["static"] = lambda path: f"/static/{path}"
# the status vocabulary for web/static/js/pages.js, from server/lifecycle.py
templates.env.globals["terminal_statuses"] = sorted(TERMINAL)
templates.env.globals["external"] = SubmissionKind.EXTERNAL
templates.env.globals["import_map"] = IMPORT_MAP


def render(request: Request, template: str, status_code: int = 200, **context: Any) -> HTMLResponse:
    nav = request.app.state.services.manifest.scenarios
    return templates.TemplateResponse(request, template, {"nav_scenarios": nav, **context}, status_code=status_code)


def render_error(request: Request, status_code: int, title: str, message: str) -> HTMLResponse:
    return render(request, "error.html", status_code=status_code, title=title, message=message)


def page_url(request: Request, **changes: Any) -> str:
    """This page's URL with some query parameters replaced (None removes one)."""
    params = {k: v for k, v in request.query_params.multi_items() if k not in changes}
    params.update({k: v for k, v in changes.items() if v is not None})
    return f"{request.url.path}?{urlencode(params, doseq=True)}" if params else request.url.path


@dataclass
class Page:
    """One page of a server-side paged list."""

    number: int
    size: int
    total: int
    url: Callable[[int], str]

    @property
    def pages(self) -> int:
        return max(1, math.ceil(self.total / self.size))

    @property
    def offset(self) -> int:
        return (self.number - 1) * self.size


def unknown_scenario(svc: Services, slug: str) -> NotFound:
    known = ", ".join(s.slug for s in svc.manifest.scenarios)
    return NotFound(f"There is no scenario {slug!r}. The scenarios are: {known}.", title="Unknown scenario")


def page_track(spec: ScenarioSpec, track: str) -> str:
    """A page's `track` (default: the scenario's); BadRequest naming the valid tracks."""
    chosen = track or spec.default_track
    if chosen not in spec.tracks:
        raise BadRequest(
            f"track={chosen!r} is not a track of this scenario; use one of: {', '.join(spec.tracks)}",
            title="Unknown track",
        )
    return chosen


@dataclass(frozen=True)
class Identity:
    """What a method is, in the words of the paper's tables."""

    g_label: str
    f_label: str
    structure_label: str
    dims: str


def identity(labels: Labels | MethodLabels | None) -> Identity:
    """Display form of a method's labels (engine.labels.describe, or a board row's MethodLabels); None: an
    external result, which has no engine config."""
    if labels is None:
        return Identity(EXTERNAL, EXTERNAL, "–", "–")
    return Identity(
        labels.renderer,
        labels.field if isinstance(labels, Labels) else labels.representation,
        "–" if labels.structure == "-" else labels.structure,
        "–" if labels.dims == "-" else labels.dims.replace("x", "×"),
    )


@dataclass
class RunRow:
    """A run in a list (home, runs, a board's in-progress list); live ones are followed by web/static/js/pages.js."""

    id: int
    method_name: str
    kind: str
    scenario: str
    status: RunStatus
    queued_at: datetime
    finished_at: datetime | None

    @property
    def terminal(self) -> bool:
        return self.status in TERMINAL

    @property
    def api_url(self) -> str:
        return f"/api/v1/runs/{self.id}"


def run_rows(session: Session, query: Select) -> list[RunRow]:
    rows = session.execute(
        query.with_only_columns(
            models.Run.id,
            models.Submission.method_name,
            models.Submission.kind,
            models.Scenario.slug,
            models.Run.status,
            models.Run.queued_at,
            models.Run.finished_at,
        )
    ).all()
    return [
        RunRow(run_id, method, kind, scenario, RunStatus(status), queued, finished)
        for run_id, method, kind, scenario, status, queued, finished in rows
    ]


def runs_query(scenario: str | None = None, status: str | None = None, viewer: models.ApiToken | None = None) -> Select:
    """Runs joined to their submission and scenario, as `viewer` may see them (server.runs.visible_to: no private
    run of another user); `status` is a RunStatus or ACTIVE_FILTER."""
    query = select(models.Run).join(models.Submission).join(models.Scenario).where(visible_to(viewer))
    if scenario:
        query = query.where(models.Scenario.slug == scenario)
    if status == ACTIVE_FILTER:
        query = query.where(models.Run.status.in_(ACTIVE))
    elif status:
        query = query.where(models.Run.status == status)
    return query


def count(session: Session, query: Select) -> int:
    return session.scalar(select(func.count()).select_from(query.with_only_columns(models.Run.id).subquery())) or 0
