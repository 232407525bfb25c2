"""The web pages: home, runs, scenario boards (the paper's Tables 3 and 4), run pages, compare.

Boards come from `server.leaderboard.build_board` (ranking, marks and top-5 marks are the service's); this
module only filters, orders and pages them for display. Every list that grows is paged on the server and
every view is a plain GET with its state in the query string, so each one is linkable and works without
JavaScript; the scripts in web/static add live progress, plots and the mesh viewer. Everything the pages
load is served by this app (no CDN): `include_pages` mounts web/static next to these routes.
"""
from __future__ import annotations

import json
import math
import shlex
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Callable
from urllib.parse import urlencode

import numpy as np
from fastapi import APIRouter, FastAPI, Query, Request
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates
from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from engine.data.sequence import DatasetError
from engine.data.sequence import Sequence as DataSequence
from engine.presets import FIELD_LABELS, LEADERBOARD_RENDERERS
from server import datasets, models, ranking
from server.app import Services
from server.db import session_scope
from server.leaderboard import BOARD_RUN_STATUSES, board_version, build_board, column_out, describe_config
from server.mesh_preview import mesh_for_display
from server.runs import run_out
from server.scenarios import ScenarioSpec
from server.schemas import LeaderboardOut, LeaderboardRow, MetricOut

WEB_DIR = Path(__file__).resolve().parents[2] / "web"
RUNS_PAGE_SIZE = 50
BOARD_PAGE_SIZE = 100
IN_PROGRESS_SHOWN = 20
LATEST_RUNS_SHOWN = 10
LOG_TAIL_LINES = 200
ACTIVE_STATUSES = ("queued", "running")

# The paper's names of the coupling structures (Table 2); G and F come labelled by describe_config.
STRUCTURES = {"coupled_base": "Coupled(base)", "coupled": "Coupled", "decoupled": "Decoupled"}
# The order of the paper's tables: G groups, then F within a group; labels the paper has no row for go last.
G_ORDER = [label for label, _ in LEADERBOARD_RENDERERS]
F_ORDER = list(FIELD_LABELS.values())
EXTERNAL = "external"

router = APIRouter(include_in_schema=False)
templates = Jinja2Templates(directory=str(WEB_DIR / "templates"))


def include_pages(app: FastAPI) -> None:
    """Serve the pages and their static files (the hook create_app calls)."""
    app.mount("/static", StaticFiles(directory=WEB_DIR / "static"), name="static")
    app.include_router(router)


# ---------------------------------------------------------------- template helpers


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


def _services(request: Request) -> Services:
    return request.app.state.services


def _render(request: Request, template: str, status_code: int = 200, **context: Any) -> HTMLResponse:
    nav = _services(request).manifest.scenarios
    return templates.TemplateResponse(request, template, {"nav_scenarios": nav, **context}, status_code=status_code)


class PageError(Exception):
    """A page cannot be shown; rendered as an HTML error page that says what to fix."""

    def __init__(self, status_code: int, title: str, message: str) -> None:
        super().__init__(message)
        self.status_code, self.title, self.message = status_code, title, message


def _error_page(request: Request, error: PageError) -> HTMLResponse:
    return _render(request, "error.html", status_code=error.status_code, title=error.title, message=error.message)


def _page_url(request: Request, **changes: Any) -> str:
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


# ---------------------------------------------------------------- views of rows


@dataclass(frozen=True)
class Identity:
    """What a method is, in the words of the paper's tables."""

    g_label: str
    f_label: str
    structure_label: str
    dims: str


def identity(labels: Mapping[str, str], kind: str) -> Identity:
    """Display form of `server.leaderboard.describe_config` labels; external results have no engine config."""
    if kind == EXTERNAL:
        return Identity(EXTERNAL, EXTERNAL, "–", "–")
    structure = labels.get("structure")
    return Identity(labels.get("renderer", "?"), labels.get("representation", "?"),
                    STRUCTURES.get(structure, structure or "–"), labels.get("dims", "–").replace("x", "×"))


@dataclass
class RunRow:
    """A run in a list (home, runs, a board's in-progress list); live ones are followed by web/static/js/pages.js."""

    id: int
    method_name: str
    kind: str
    scenario: str
    status: str
    queued_at: datetime
    finished_at: datetime | None

    @property
    def terminal(self) -> bool:
        return self.status in models.TERMINAL_STATUSES

    @property
    def api_url(self) -> str:
        return f"/api/v1/runs/{self.id}"


def _run_rows(session: Session, query) -> list[RunRow]:
    rows = session.execute(
        query.with_only_columns(models.Run.id, models.Submission.method_name, models.Submission.kind,
                                models.Scenario.slug, models.Run.status, models.Run.queued_at, models.Run.finished_at)
    ).all()
    return [RunRow(*row) for row in rows]


def _runs_query(scenario: str | None = None, status: str | None = None):
    query = select(models.Run).join(models.Submission).join(models.Scenario)
    if scenario:
        query = query.where(models.Scenario.slug == scenario)
    if status == "active":
        query = query.where(models.Run.status.in_(ACTIVE_STATUSES))
    elif status:
        query = query.where(models.Run.status == status)
    return query


def _count(session: Session, query) -> int:
    return session.scalar(select(func.count()).select_from(query.with_only_columns(models.Run.id).subquery()))


# ---------------------------------------------------------------- home and runs


def _curl_examples(request: Request, scenario: str) -> tuple[str, str]:
    base = str(request.base_url).rstrip("/")
    body = json.dumps({"method_name": "Dense grid, SDF(direct)", "scenario": scenario, "preset": "quick",
                       "overrides": ["field.type=dense", "renderer.type=sdf_direct"]})
    json_header = '-H "Content-Type: application/json"'
    validate = f"curl -sS -X POST {base}/api/v1/runs/validate {json_header} \\\n  -d {shlex.quote(body)}"
    submit = (f"curl -sS -X POST {base}/api/v1/runs {json_header} \\\n"
              f"  -H \"Authorization: Bearer $NERFSLAM_TOKEN\" -H \"Idempotency-Key: $(uuidgen)\" \\\n"
              f"  -d {shlex.quote(body)}")
    return validate, submit


@router.get("/", response_class=HTMLResponse)
def home(request: Request) -> HTMLResponse:
    """The scenarios, the latest runs with live status, and how to submit."""
    services = _services(request)
    with session_scope(services.factory) as session:
        counts = dict(session.execute(
            _runs_query().where(models.Run.is_current.is_(True), models.Run.status.in_(BOARD_RUN_STATUSES))
            .group_by(models.Scenario.slug).with_only_columns(models.Scenario.slug, func.count(models.Run.id))
        ).all())
        active = dict(session.execute(
            _runs_query(status="active").group_by(models.Scenario.slug)
            .with_only_columns(models.Scenario.slug, func.count(models.Run.id))
        ).all())
        latest = _run_rows(session, _runs_query().order_by(models.Run.id.desc()).limit(LATEST_RUNS_SHOWN))
    scenarios = [{"slug": s.slug, "title": s.title, "sequences": [q.slug for q in s.sequences],
                  "ranked": counts.get(s.slug, 0), "active": active.get(s.slug, 0)}
                 for s in services.manifest.scenarios]
    validate, submit = _curl_examples(request, "demo-lab")
    return _render(request, "home.html", scenarios=scenarios, latest_runs=latest, curl_validate=validate,
                   curl_submit=submit, token_command="NERFSLAM_DATA_DIR=/path/to/data nerfslam tokens create --name my-lab")


@router.get("/runs", response_class=HTMLResponse)
def runs_list(request: Request, scenario: str = "", status: str = "", page: int = Query(1, ge=1)) -> HTMLResponse:
    """Every run, newest first, paged on the server; filters by scenario and status."""
    services = _services(request)
    statuses = ["active", *models.RUN_STATUSES]
    if status and status not in statuses:
        return _error_page(request, PageError(400, "Unknown status", f"status={status!r} is not a run status; "
                                              f"use one of: {', '.join(statuses)} (or leave it empty for all)"))
    if scenario and services.manifest.get(scenario) is None:
        return _error_page(request, _unknown_scenario(services, scenario))
    with session_scope(services.factory) as session:
        query = _runs_query(scenario or None, status or None)
        current = Page(page, RUNS_PAGE_SIZE, _count(session, query), lambda n: _page_url(request, page=n))
        rows = _run_rows(session, query.order_by(models.Run.id.desc()).offset(current.offset).limit(current.size))
    return _render(request, "runs.html", runs=rows, page=current, statuses=statuses,
                   scenario_slugs=[s.slug for s in services.manifest.scenarios],
                   chosen={"scenario": scenario, "status": status})


def _unknown_scenario(services: Services, slug: str) -> PageError:
    known = ", ".join(s.slug for s in services.manifest.scenarios)
    return PageError(404, "Unknown scenario", f"There is no scenario {slug!r}. The scenarios are: {known}.")


# ---------------------------------------------------------------- scenario board


@dataclass
class BoardItem:
    row: LeaderboardRow
    identity: Identity
    group_span: int = 0  # > 0 on the first row of a G group in the grouped view: the rowspan of its G cell


def _position(order: list[str], value: str) -> int:
    return order.index(value) if value in order else len(order)


def _grouped_order(item: BoardItem) -> tuple:
    """The paper's row order: by G, then F (external results last), then structure, dims, submission time."""
    i = item.identity
    return (i.g_label == EXTERNAL, _position(G_ORDER, i.g_label), i.g_label, _position(F_ORDER, i.f_label),
            i.f_label, i.structure_label, i.dims, item.row.created_at, item.row.run_id)


# the columns a board sorts by besides its metrics
TEXT_SORTS: dict[str, Callable[[BoardItem], Any]] = {
    "g": _grouped_order,
    "f": lambda it: (_position(F_ORDER, it.identity.f_label), it.identity.f_label, _grouped_order(it)),
    "method": lambda it: it.row.method_name.casefold(),
}


def sort_board(items: list[BoardItem], key: str | None, order: str) -> list[BoardItem]:
    """Rows in the paper's grouped order (key None) or by one column; rows without a value stay last."""
    if key is None:
        return sorted(items, key=_grouped_order)
    value = TEXT_SORTS.get(key) or (lambda it: it.row.cells[key].value)
    present = [it for it in items if value(it) is not None]
    missing = [it for it in items if value(it) is None]
    return sorted(present, key=value, reverse=order == "desc") + missing


@dataclass
class BoardSort:
    key: str | None
    order: str
    directions: Mapping[str, str]  # metric key -> "lower" | "higher"
    request: Request

    def url(self, key: str | None) -> str:
        """The board sorted by `key` (None: grouped): the current column flips, a new metric shows its best first."""
        if key is None:
            return _page_url(self.request, sort=None, order=None, page=None)
        if key == self.key:
            order = "desc" if self.order == "asc" else "asc"
        else:
            order = "desc" if self.directions.get(key) == "higher" else "asc"
        return _page_url(self.request, sort=key, order=order, page=None)


BOARD_FILTERS = (("g", "𝒢 (rendering)"), ("f", "ℱ (representation)"), ("structure", "Structure"), ("kind", "Source"))


def _filter_value(item: BoardItem, name: str) -> str:
    return {"g": item.identity.g_label, "f": item.identity.f_label, "structure": item.identity.structure_label,
            "kind": item.row.kind}[name]


def _filter_options(items: list[BoardItem]) -> list[tuple[str, str, list[str]]]:
    """Each filter with the values present on the board, in the paper's order."""
    orders = {"g": G_ORDER, "f": F_ORDER, "structure": list(STRUCTURES.values()), "kind": ["engine", EXTERNAL]}
    out = []
    for name, title in BOARD_FILTERS:
        present = {_filter_value(it, name) for it in items} - {"–"}
        out.append((name, title, sorted(present, key=lambda v: (_position(orders[name], v), v))))
    return out


def _mark_groups(items: list[BoardItem]) -> None:
    """Set the rowspan of the G cell on the first row of each run of rows with the same G."""
    start = 0
    for i in range(1, len(items) + 1):
        if i == len(items) or items[i].identity.g_label != items[start].identity.g_label:
            items[start].group_span = i - start
            start = i


def _cached_board(services: Services, session: Session, spec: ScenarioSpec) -> LeaderboardOut:
    """build_board behind the service's board cache (keyed by the board's version, as the API's is)."""
    version = board_version(session, spec.slug)
    key = (spec.slug, None, "page")
    cached = services.board_cache.get(key)
    if cached is None or cached[0] != version:
        cached = services.board_cache[key] = (version, build_board(session, spec))
    return cached[1]


def _column_groups(columns: Sequence[MetricOut]) -> list[tuple[str, int]]:
    groups: list[tuple[str, int]] = []
    for column in columns:
        if groups and groups[-1][0] == column.group:
            groups[-1] = (column.group, groups[-1][1] + 1)
        else:
            groups.append((column.group, 1))
    return groups


@router.get("/scenarios/{slug}", response_class=HTMLResponse)
def scenario_board(
    request: Request, slug: str, sort: str = "", order: str = "asc", g: str = "", f: str = "", structure: str = "",
    kind: str = "", per_sequence: str = "", page: int = Query(1, ge=1),
) -> HTMLResponse:
    """A scenario's leaderboard in the layout of the paper's Table 3 (lab) or 4 (practical)."""
    services = _services(request)
    spec = services.manifest.get(slug)
    if spec is None:
        return _error_page(request, _unknown_scenario(services, slug))
    columns = [column_out(c) for c in spec.columns]
    directions = {c.key: c.direction for c in columns}
    sortable = [*TEXT_SORTS, *directions]
    if sort and sort not in sortable:
        return _error_page(request, PageError(400, "Unknown sort column", f"sort={sort!r} is not a column of this "
                                              f"board; sort by one of: {', '.join(sortable)}"))
    if order not in ("asc", "desc"):
        return _error_page(request, PageError(400, "Unknown sort order", f"order={order!r}: use asc or desc"))
    if per_sequence and per_sequence not in directions:
        return _error_page(request, PageError(400, "Unknown metric", f"per_sequence={per_sequence!r} is not a metric "
                                              f"of this board; use one of: {', '.join(directions)}"))
    with session_scope(services.factory) as session:
        board = _cached_board(services, session, spec)
        in_progress_query = _runs_query(slug, "active")
        in_progress_total = _count(session, in_progress_query)
        in_progress = _run_rows(session, in_progress_query.order_by(models.Run.id.desc()).limit(IN_PROGRESS_SHOWN))
    items = [BoardItem(row, identity(row.labels, row.kind)) for row in board.rows]
    chosen = {"g": g, "f": f, "structure": structure, "kind": kind}
    shown = sort_board([it for it in items if all(not v or _filter_value(it, k) == v for k, v in chosen.items())],
                       sort or None, order)
    current = Page(page, BOARD_PAGE_SIZE, len(shown), lambda n: _page_url(request, page=n))
    rows = shown[current.offset:current.offset + current.size]
    if not sort:
        _mark_groups(rows)
    api = f"/api/v1/leaderboards/{slug}"
    return _render(
        request, "board.html", scenario=spec, columns=columns, column_groups=_column_groups(columns), rows=rows,
        grouped=not sort, filters=_filter_options(items), chosen=chosen, filtered=any(chosen.values()),
        board_size=len(items), page=current, sort=BoardSort(sort or None, order, directions, request),
        per_sequence=next((c for c in columns if c.key == per_sequence), None),
        marks_third=any(c.marked_ranks >= 3 for c in columns),
        exports={"csv": f"{api}?format=csv", "latex": f"{api}?format=latex", "json": api},
        in_progress=in_progress, in_progress_more=max(0, in_progress_total - len(in_progress)),
    )


# ---------------------------------------------------------------- run page


def _artifacts(run: models.Run) -> dict[tuple[str, str], models.Artifact]:
    return {(a.sequence.slug, a.kind): a for a in run.artifacts}


def _log_tail(services: Services, artifact: models.Artifact | None) -> dict | None:
    if artifact is None:
        return None
    try:
        lines = services.store.path(artifact.relpath).read_text(errors="replace").splitlines()
    except OSError:
        return None
    tail = lines[-LOG_TAIL_LINES:]
    return {"text": "\n".join(tail), "lines": len(tail), "truncated": len(lines) > len(tail)}


def _download_url(run_id: int, sequence: str, kind: str) -> str:
    """The REST API's download of a stored artifact."""
    return f"/api/v1/runs/{run_id}/artifacts/{sequence}/{kind}"


def _load_run(session: Session, run_id: int) -> models.Run:
    run = session.scalar(
        select(models.Run).where(models.Run.id == run_id).options(
            selectinload(models.Run.submission).selectinload(models.Submission.scenario),
            selectinload(models.Run.results).selectinload(models.SequenceResult.sequence),
            selectinload(models.Run.progress).selectinload(models.Progress.sequence),
            selectinload(models.Run.artifacts).selectinload(models.Artifact.sequence),
        )
    )
    if run is None:
        raise PageError(404, "Unknown run", f"There is no run {run_id}. The runs are listed at /runs.")
    return run


@router.get("/runs/{run_id}", response_class=HTMLResponse)
def run_page(request: Request, run_id: int) -> HTMLResponse:
    """Config, timeline with live progress, per-sequence metrics and errors, plots, mesh viewer, downloads."""
    services = _services(request)
    with session_scope(services.factory) as session:
        try:
            run = _load_run(session, run_id)
        except PageError as error:
            return _error_page(request, error)
        out = run_out(run)
        config = run.submission.config
        results = {r.sequence.slug: r for r in run.results}
        artifacts = _artifacts(run)
        sequences = []
        for seq in out.sequences:
            result = results.get(seq.sequence)
            sequences.append({
                "slug": seq.sequence, "status": seq.status, "error": seq.error,
                "metrics": result.metrics if result else {},
                "log_tail": _log_tail(services, artifacts.get((seq.sequence, "log"))) if seq.error else None,
            })
    spec = services.manifest.get(out.scenario)
    detail = []
    for seq in out.sequences:
        kinds = sorted(kind for (slug, kind) in artifacts if slug == seq.sequence)
        if not kinds:
            continue
        detail.append({
            "slug": seq.sequence,
            "plots_url": f"/runs/{run_id}/sequences/{seq.sequence}/plots.json",
            "mesh_url": f"/runs/{run_id}/sequences/{seq.sequence}/mesh.ply" if "mesh" in kinds else None,
            "downloads": [{"kind": k, "url": _download_url(run_id, seq.sequence, k),
                           "bytes": artifacts[(seq.sequence, k)].bytes} for k in kinds],
        })
    timeline = [("queued", out.queued_at), ("started", out.started_at),
                (out.status if out.status in models.TERMINAL_STATUSES else "finished", out.finished_at)]
    return _render(
        request, "run.html", run=out, terminal=out.status in models.TERMINAL_STATUSES,
        identity=identity(describe_config(config), out.kind), columns=[column_out(c) for c in spec.columns] if spec else [],
        sequences=sequences, detail_sequences=detail, timeline=timeline,
        config_json=json.dumps(config, indent=2) if config else None,
    )


@router.get("/runs/{run_id}/config.json")
def run_config(request: Request, run_id: int) -> Response:
    """The submission's complete engine config as a download."""
    with session_scope(_services(request).factory) as session:
        try:
            config = _load_run(session, run_id).submission.config
        except PageError as error:
            return JSONResponse({"detail": error.message}, status_code=error.status_code)
    if not config:
        return JSONResponse({"detail": f"run {run_id} is an external submission: it has no engine config"},
                            status_code=404)
    return Response(json.dumps(config, indent=2), media_type="application/json",
                    headers={"Content-Disposition": f'attachment; filename="run-{run_id}-config.json"'})


def _sequence_files(services: Services, session: Session, run_id: int, sequence: str) -> dict[str, Path]:
    """kind -> stored file of one sequence of a run."""
    artifacts = session.scalars(
        select(models.Artifact).join(models.Sequence)
        .where(models.Artifact.run_id == run_id, models.Sequence.slug == sequence)
    )
    return {a.kind: services.store.path(a.relpath) for a in artifacts}


@router.get("/runs/{run_id}/sequences/{sequence}/mesh.ply")
def mesh_preview(request: Request, run_id: int, sequence: str) -> Response:
    """The sequence's mesh for the viewer: decimated (and cached) when large."""
    services = _services(request)
    with session_scope(services.factory) as session:
        path = _sequence_files(services, session, run_id, sequence).get("mesh")
    if path is None or not path.is_file():
        return JSONResponse({"detail": f"run {run_id} has no mesh for sequence {sequence!r}"}, status_code=404)
    return FileResponse(mesh_for_display(path), media_type="application/octet-stream")


def top_view_axes(gt_xyz: np.ndarray) -> tuple[int, int]:
    """The two world axes of a top view: all but the one the camera moves least along (its height axis).

    Datasets disagree on which axis is up (Replica z, NeuralRGBD y); a hand-held camera stays near one height.
    """
    spread = np.nanstd(gt_xyz, axis=0)
    up = int(np.argmin(spread))
    a, b = [axis for axis in range(3) if axis != up]
    return a, b


def trajectory_plot(est_path: Path, sequence: DataSequence | None) -> dict:
    """Plot data of a trajectory: top view of the estimate and the ground truth, position error per frame.

    Rows are matched to the sequence's frames as the evaluation does (`match_frames`: frame indices, or
    timestamps for results of other systems) and the estimate is aligned to the ground truth as ATE is
    (`ate`: rigid, no scale). Without the sequence (dataset not available here) it is drawn as estimated.
    """
    from engine.metrics.trajectory import ate, match_frames, read_trajectory

    stamps, est = read_trajectory(est_path)
    if sequence is None:
        xyz = est[:, :3, 3]
        a, b = top_view_axes(xyz)
        return {"axes": ["xyz"[a], "xyz"[b]], "frames": _floats(stamps), "gt": None,
                "estimate": [_floats(xyz[:, a]), _floats(xyz[:, b])], "error_cm": None, "ate_rmse_cm": None}
    rows, frames = match_frames(stamps, len(sequence), sequence.timestamps)
    result = ate(est[rows], sequence.gt_poses[frames])
    gt_xyz = sequence.gt_poses[frames][result.valid, :3, 3]
    a, b = top_view_axes(gt_xyz)
    return {
        "axes": ["xyz"[a], "xyz"[b]],
        "frames": _floats(frames[result.valid]),
        "gt": [_floats(gt_xyz[:, a]), _floats(gt_xyz[:, b])],
        "estimate": [_floats(result.aligned[:, a]), _floats(result.aligned[:, b])],
        "error_cm": _floats(100.0 * result.errors),
        "ate_rmse_cm": result.rmse_cm,
    }


def _floats(values: Sequence[float] | np.ndarray) -> list[float | None]:
    """JSON has no NaN: non-finite values become null (a gap in the plot)."""
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values, dtype=float)]


@router.get("/runs/{run_id}/sequences/{sequence}/plots.json")
def plot_data(request: Request, run_id: int, sequence: str) -> JSONResponse:
    """What the run page plots for one sequence: the trajectory (see `trajectory_plot`) and the curves.

    `problems` says why something is missing (unreadable file, ground truth not available on this server).
    """
    from engine.data import open_sequence

    services = _services(request)
    with session_scope(services.factory) as session:
        files = _sequence_files(services, session, run_id, sequence)
        run = session.get(models.Run, run_id)
        spec = services.manifest.get(run.submission.scenario.slug) if run else None
        folder = datasets.sequence_dir(session, services.settings, spec, sequence) if spec else None
    body: dict[str, Any] = {"trajectory": None, "curves": None, "problems": []}
    if "trajectory_tum" in files:
        ground_truth = None
        try:
            if folder is None:
                raise DatasetError(f"the dataset of sequence {sequence!r} is not registered on this server")
            ground_truth = open_sequence(folder)
        except DatasetError as exc:
            body["problems"].append(f"ground truth: {exc}")
        try:
            body["trajectory"] = trajectory_plot(files["trajectory_tum"], ground_truth)
        except ValueError as exc:  # a malformed or too short trajectory: say why instead of plotting
            body["problems"].append(f"trajectory: {exc}")
    if "curves" in files:
        try:
            curves = json.loads(files["curves"].read_text())
            body["curves"] = {k: _floats(curves.get(k, [])) for k in ("psnr", "depth_l1_cm")}
        except (OSError, ValueError) as exc:
            body["problems"].append(f"curves.json: {exc}")
    return JSONResponse(body)


# ---------------------------------------------------------------- compare


def _flatten(config: Mapping[str, Any] | None, prefix: str = "") -> Iterator[tuple[str, Any]]:
    for key, value in (config or {}).items():
        if isinstance(value, Mapping):
            yield from _flatten(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def config_differences(configs: Sequence[Mapping[str, Any] | None]) -> list[tuple[str, list[str]]]:
    """The dotted config keys whose values are not the same in every config, with each config's value."""
    flat = [dict(_flatten(c)) for c in configs]
    keys = sorted(set().union(*flat))
    rows = []
    for key in keys:
        values = [json.dumps(f[key]) if key in f else "–" for f in flat]
        if len(set(values)) > 1:
            rows.append((key, values))
    return rows


def compare_cells(values: Sequence[float | None], failed: Sequence[bool], direction: str,
                  precision: int) -> list[dict]:
    """Each run's value against the first run's, at display precision: better / worse / equal, and the delta."""
    reference = values[0]
    cells = []
    for i, (value, fail) in enumerate(zip(values, failed)):
        cell = {"value": value, "failed": fail, "verdict": "", "delta": None}
        if i > 0 and value is not None and reference is not None:
            delta = round(value - reference, precision)
            cell["delta"] = delta
            better = delta < 0 if direction == "lower" else delta > 0
            cell["verdict"] = "" if delta == 0 else "better" if better else "worse"
        cells.append(cell)
    return cells


@router.get("/compare", response_class=HTMLResponse)
def compare(request: Request, run: list[int] = Query([])) -> HTMLResponse:
    """Two or more runs of one scenario side by side, metric by metric, against the first one."""
    services = _services(request)
    if len(set(run)) < 2:
        return _error_page(request, PageError(400, "Pick two runs", "Compare needs at least two different runs: "
                                              "tick them on a scenario board, or open /compare?run=1&run=2."))
    with session_scope(services.factory) as session:
        try:
            loaded = [_load_run(session, run_id) for run_id in dict.fromkeys(run)]
        except PageError as error:
            return _error_page(request, error)
        scenarios = {r.submission.scenario.slug for r in loaded}
        if len(scenarios) > 1:
            return _error_page(request, PageError(400, "Different scenarios", "These runs belong to different "
                                                  f"scenarios ({', '.join(sorted(scenarios))}); compare runs of one scenario."))
        outs = [run_out(r) for r in loaded]
        per_run = [{res.sequence.slug: res for res in r.results} for r in loaded]
        configs = [r.submission.config for r in loaded]
        views = [{"id": o.id, "method_name": o.method_name, "status": o.status,
                  "identity": identity(describe_config(c), o.kind)} for o, c in zip(outs, configs)]
    spec = services.manifest.get(outs[0].scenario)
    columns = [column_out(c) for c in spec.columns]
    keys = [c.key for c in columns]
    metric_rows = []
    slugs = [q.slug for q in spec.sequences]
    for sequence in [None, *slugs]:
        if sequence is None:  # the board's number: the mean over all sequences, none unless all finished
            finished = [[r[q].metrics for q in slugs if q in r and r[q].status != "failed"] for r in per_run]
            values = [ranking.mean_over_sequences(f, keys) if len(f) == len(slugs) else {} for f in finished]
            failed = [False] * len(loaded)
        elif any(sequence in r for r in per_run):
            values = [r[sequence].metrics if sequence in r else {} for r in per_run]
            failed = [sequence in r and r[sequence].status == "failed" for r in per_run]
        else:
            continue
        for n, column in enumerate(columns):
            metric_rows.append({
                "key": column.key, "label": column.label, "unit": column.unit, "direction": column.direction,
                "precision": column.precision, "sequence": sequence, "first_of_sequence": n == 0,
                "cells": compare_cells([v.get(column.key) for v in values], failed, column.direction, column.precision),
            })
    return _render(request, "compare.html", scenario=spec, runs=views, metric_rows=metric_rows,
                   config_rows=config_differences(configs))


__all__ = ["include_pages", "router", "trajectory_plot", "top_view_axes", "compare_cells", "config_differences",
           "format_metric", "identity", "Identity"]
