"""A scenario's board in the layout of the paper's Table 3 (lab) or 4 (practical), and each of its sequences'
own board, one track at a time.

The board comes from the service's shared cache (`Services.boards`, server/boards: grouping of repeats,
ranking, marks, top-5 marks, the paper's printed rows); this module only filters, orders and pages it for
display, and turns only the shown page into rows. Runs with a failed or diverged sequence come after the
complete ones, in a block of their own; unofficial runs (a protocol key changed, frames missing) and the
paper's printed rows each have a block of their own too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Annotated, Any
from urllib.parse import urlencode

from fastapi import APIRouter, Query, Request
from fastapi.responses import HTMLResponse
from markupsafe import Markup
from sqlalchemy.orm import Session

from engine.labels import FIELD_ORDER, RENDERER_ORDER, STRUCTURE_ORDER, position
from engine.metrics.catalog import METRICS
from server import datasets, models
from server.boards import published as paper
from server.boards.build import MIXED
from server.boards.live import LiveView
from server.boards.view import HARDWARE_DEPENDENT, RankedRow, column_out, parse_extra, row_out
from server.db import session_scope
from server.deps import PageNumber, ServicesDep
from server.errors import BadRequest, NotFound
from server.routers.pages.common import (
    ACTIVE_FILTER,
    Identity,
    Page,
    count,
    identity,
    page_track,
    page_url,
    render,
    run_rows,
    runs_query,
    templates,
    unknown_scenario,
)
from server.routers.pages.figures import DEFAULT_METRIC, FigureBoard, board_figures
from server.scenarios import ScenarioSpec
from server.schemas import LeaderboardOut, LeaderboardRow, MetricOut, SubmissionKind

BOARD_PAGE_SIZE = 100
IN_PROGRESS_SHOWN = 20
UNOFFICIAL_SHOWN = 100
GROUPINGS = ("g", "hardware")  # the paper's G groups (default), or one block of rows per hardware

router = APIRouter(include_in_schema=False)


@dataclass
class BoardItem:
    ranked: RankedRow
    identity: Identity
    order: int  # its place in the board's one order (server.boards.view.row_order)
    row: LeaderboardRow | None = None  # what the template shows: made for the shown page only
    group_span: int = 0  # > 0 on the first row of a G group in the grouped view: the rowspan of its G cell
    hardware_head: str | None = None  # on the first row of a hardware block (group=hardware): its label
    incomplete_head: bool = False  # on the first row with a failed or diverged sequence

    @property
    def complete(self) -> bool:
        return self.ranked.entry.complete


def _f_first(item: BoardItem) -> tuple:
    """By F in the paper's order, then in the board's order."""
    return (position(FIELD_ORDER, item.identity.f_label), item.identity.f_label, item.order)


# the columns a board sorts by besides its metrics
TEXT_SORTS: dict[str, Callable[[BoardItem], Any]] = {
    "g": lambda it: it.order,
    "f": _f_first,
    "method": lambda it: it.ranked.entry.method_name.casefold(),
}


def sort_board(items: list[BoardItem], key: str | None, order: str, by_hardware: bool = False) -> list[BoardItem]:
    """Rows in the board's one order (key None: the paper's, as the API and the exports list them) or by one
    column; rows without a value stay last, and rows with a failed or diverged sequence after them (fewest
    failures first). `by_hardware`: the board's order within one block per hardware."""
    complete = [it for it in items if it.complete]
    incomplete = [it for it in items if not it.complete]
    if key is None:
        if by_hardware:
            complete = sorted(complete, key=lambda it: (it.ranked.entry.hardware, it.order))
        return complete + incomplete
    value: Callable[[BoardItem], Any] = TEXT_SORTS.get(key) or (lambda it: it.ranked.values[key])
    present = [it for it in complete if value(it) is not None]
    missing = [it for it in complete if value(it) is None]
    return sorted(present, key=value, reverse=order == "desc") + missing + incomplete


@dataclass
class BoardSort:
    key: str | None
    order: str
    directions: Mapping[str, str]  # metric key -> "lower" | "higher"
    request: Request

    def url(self, key: str | None) -> str:
        """The board sorted by `key` (None: grouped): the current column flips, a new metric shows its best first."""
        if key is None:
            return page_url(self.request, sort=None, order=None, page=None)
        if key == self.key:
            order = "desc" if self.order == "asc" else "asc"
        else:
            order = "desc" if self.directions.get(key) == "higher" else "asc"
        return page_url(self.request, sort=key, order=order, page=None)


BOARD_FILTERS = (("g", "𝒢 (rendering)"), ("f", "ℱ (representation)"), ("structure", "Structure"), ("kind", "Source"))
FILTER_ORDERS: dict[str, list[str]] = {
    "g": RENDERER_ORDER,
    "f": FIELD_ORDER,
    "structure": STRUCTURE_ORDER,
    "kind": list(SubmissionKind),
}


def _filter_options(live: LiveView) -> list[tuple[str, str, list[str]]]:
    """Each filter with the values present on the board's rows, in the paper's order."""
    out = []
    at = live.official_positions()
    for name, title in BOARD_FILTERS:
        present = live.present(name, at) - {"–"}
        out.append((name, title, sorted(present, key=lambda v: (position(FILTER_ORDERS[name], v), v))))
    return out


def _items(session: Session, live: LiveView, positions: Any, first: int) -> list[BoardItem]:
    """The rows at these positions of the view, built (server.boards.live) and as the template shows them."""
    return [
        BoardItem(row, identity(row.entry.labels), first + i, row=row_out(board_view, row))
        for i, (board_view, row) in enumerate(live.rows(session, positions))
    ]


def _marked_items(
    session: Session, live: LiveView, positions: Any, first: int, sort: str, by_hardware: bool
) -> list[BoardItem]:
    """_items, with the board's blocks marked where the page shows them (its own order, not a sort's)."""
    items = _items(session, live, positions, first)
    if not sort:
        _mark_groups(items, by_hardware)
    return items


def _rows_html(
    spec: ScenarioSpec, columns: list[MetricOut], rows: list[BoardItem], grouped: bool, metric: str
) -> Markup:
    per_sequence = next((c for c in columns if c.key == metric), None)
    context = dict(scenario=spec, columns=columns, rows=rows, grouped=grouped, per_sequence=per_sequence)
    return Markup(templates.get_template("_board_rows.html").render(context, protocol=spec.protocol))


def _mark_groups(items: list[BoardItem], by_hardware: bool = False) -> None:
    """Set the rowspan of the G cell on the first row of each run of rows with the same G (and hardware, and
    completeness), the label of each hardware block's first row and the head of the incomplete block."""

    def block(item: BoardItem) -> tuple:
        return (item.complete, item.identity.g_label, item.ranked.entry.hardware if by_hardware else None)

    start = 0
    for i in range(1, len(items) + 1):
        if i == len(items) or block(items[i]) != block(items[start]):
            items[start].group_span = i - start
            start = i
    for i, item in enumerate(items):
        previous = items[i - 1] if i else None
        if (
            by_hardware
            and item.complete
            and (previous is None or item.ranked.entry.hardware != previous.ranked.entry.hardware)
        ):
            item.hardware_head = item.ranked.entry.hardware
        item.incomplete_head = not item.complete and (previous is None or previous.complete)


def hardware_note(board: LeaderboardOut) -> str | None:
    """What the board says beside its timing columns when its rows ran on different machines."""
    timing = [c.label for c in board.columns if c.key in HARDWARE_DEPENDENT]
    if not board.mixed_hardware or not timing:
        return None
    return (
        f"{' and '.join(timing)} come from different hardware: {'; '.join(board.hardware)}. "
        "Filter or group by hardware to compare like with like."
    )


def _column_groups(columns: Sequence[MetricOut]) -> list[tuple[str, int]]:
    groups: list[tuple[str, int]] = []
    for column in columns:
        if groups and groups[-1][0] == column.group:
            groups[-1] = (column.group, groups[-1][1] + 1)
        else:
            groups.append((column.group, 1))
    return groups


Extra = Annotated[list[str], Query(max_length=50)]
HardwareLabel = Annotated[str, Query(max_length=300)]
TrackName = Annotated[str, Query(max_length=16)]


@dataclass(frozen=True)
class BoardOptions:
    """How the page shows its board: track, sort column and order, filters, per-sequence columns, grouping, and
    whether the unofficial rows and the paper's printed rows show."""

    track: str
    sort: str
    order: str
    chosen: dict[str, str]  # filter name -> value ("" for all)
    per_sequence: str
    group: str
    unofficial: bool
    published: bool


def _flag(value: str, name: str, default: bool) -> bool:
    if value == "":
        return default
    if value not in ("0", "1"):
        raise BadRequest(f"{name}={value!r}: use 1 (show) or 0 (hide)", title="Unknown option")
    return value == "1"


@router.get("/scenarios/{slug}", response_class=HTMLResponse)
def scenario_board(
    request: Request,
    svc: ServicesDep,
    slug: str,
    track: TrackName = "",
    sort: str = "",
    order: str = "asc",
    g: str = "",
    f: str = "",
    structure: str = "",
    kind: str = "",
    per_sequence: str = "",
    extra: Extra = [],  # noqa: B006 (FastAPI copies query defaults)
    hardware: HardwareLabel = "",
    group: str = "g",
    unofficial: str = "",
    paper: str = "",
    page: PageNumber = 1,
) -> HTMLResponse:
    """A scenario's leaderboard on one track in the layout of the paper's Table 3 (lab) or 4 (practical); `extra`
    switches more catalog columns on, `hardware` keeps one machine's runs (ranked among themselves),
    `group=hardware` shows one block of rows per machine, `unofficial=1` the unofficial runs, `paper=0` hides
    the paper's printed rows."""
    spec = svc.manifest.get(slug)
    if spec is None:
        raise unknown_scenario(svc, slug)
    options = BoardOptions(
        page_track(spec, track),
        sort,
        order,
        {"g": g, "f": f, "structure": structure, "kind": kind},
        per_sequence,
        group,
        _flag(unofficial, "unofficial", False),
        _flag(paper, "paper", True),
    )
    return _board_page(request, svc, spec, None, options, extra, hardware, page)


@router.get("/scenarios/{slug}/sequences/{sequence}", response_class=HTMLResponse)
def sequence_board(
    request: Request,
    svc: ServicesDep,
    slug: str,
    sequence: str,
    track: TrackName = "",
    sort: str = "",
    order: str = "asc",
    g: str = "",
    f: str = "",
    structure: str = "",
    kind: str = "",
    extra: Extra = [],  # noqa: B006 (FastAPI copies query defaults)
    hardware: HardwareLabel = "",
    group: str = "g",
    unofficial: str = "",
    page: PageNumber = 1,
) -> HTMLResponse:
    """One sequence's own board: the runs of one track that ran it, ranked on it alone (those it failed or
    diverged on last), with the scenario board's columns, filters and exports."""
    spec = svc.manifest.get(slug)
    if spec is None:
        raise unknown_scenario(svc, slug)
    if spec.sequence(sequence) is None:
        known = ", ".join(q.slug for q in spec.sequences)
        raise NotFound(
            f"Scenario {slug!r} has no sequence {sequence!r}. Its sequences are: {known}.", title="Unknown sequence"
        )
    options = BoardOptions(
        page_track(spec, track),
        sort,
        order,
        {"g": g, "f": f, "structure": structure, "kind": kind},
        "",
        group,
        _flag(unofficial, "unofficial", False),
        False,
    )
    return _board_page(request, svc, spec, sequence, options, extra, hardware, page)


def register_command(dataset: str) -> str:
    """What an operator runs to register a dataset (docs/deploy.md)."""
    return f"nerfslam datasets register {dataset} /path/to/{dataset}"


def _board_page(
    request: Request,
    svc: ServicesDep,
    spec: ScenarioSpec,
    sequence: str | None,
    options: BoardOptions,
    extra: list[str],
    hardware: str,
    page: int,
) -> HTMLResponse:
    extra_keys = parse_extra(extra, spec)
    if options.group not in GROUPINGS:
        raise BadRequest(f"group={options.group!r}: use one of {', '.join(GROUPINGS)}", title="Unknown grouping")
    slug, track = spec.slug, options.track
    sort, order, per_sequence = options.sort, options.order, options.per_sequence
    if order not in ("asc", "desc"):
        raise BadRequest(f"order={order!r}: use asc or desc", title="Unknown sort order")
    chosen = options.chosen
    by_hardware = options.group == "hardware"
    with session_scope(svc.factory) as session:
        with svc.boards.reading(session, spec, sequence, track) as every:
            hardware_options = every.hardware
        with svc.boards.reading(session, spec, sequence, track, extra_keys, hardware or None) as ranked:
            in_progress_query = runs_query(slug, ACTIVE_FILTER)
            in_progress_total = count(session, in_progress_query)
            in_progress = run_rows(session, in_progress_query.order_by(models.Run.id.desc()).limit(IN_PROGRESS_SHOWN))
            # the per-sequence figure draws the metric of the per-sequence columns
            per_sequence_metric = options.per_sequence if options.per_sequence in METRICS else DEFAULT_METRIC
            where = FigureBoard(spec, sequence, track, hardware or None)
            figures = board_figures(svc, session, where, per_sequence_metric)
            missing = datasets.missing(session, spec)
            columns = [column_out(c) for c in ranked.columns]
            directions = {c.key: c.direction for c in columns}
            sortable = [*TEXT_SORTS, *directions]
            if sort and sort not in sortable:
                raise BadRequest(
                    f"sort={sort!r} is not a column of this board; sort by one of: {', '.join(sortable)}",
                    title="Unknown sort column",
                )
            if per_sequence and per_sequence not in directions:
                raise BadRequest(
                    f"per_sequence={per_sequence!r} is not a metric of this board; use one of: {', '.join(directions)}",
                    title="Unknown metric",
                )
            # the rows as the page sorts and filters them (server.boards.live), only the shown page built
            shown = ranked.ordered(session, sort or None, order, by_hardware, chosen)
            board_size = ranked.total
            current = Page(page, BOARD_PAGE_SIZE, len(shown), lambda n: page_url(request, page=n))
            at = shown[current.offset : current.offset + current.size]
            shown_rows = ("page", sort, order, by_hardware, tuple(chosen.items()), current.offset)
            rows = ranked.remember(
                shown_rows, lambda: _marked_items(session, ranked, at, current.offset, sort, by_hardware)
            )
            # the ranked rows are most of the page's markup: rendered once while the board and the view stay
            rows_html = ranked.remember(
                (*shown_rows, "html", per_sequence),
                lambda: _rows_html(spec, columns, rows, not sort, per_sequence),
            )
            unofficial = (
                ranked.remember(
                    "unofficial-items",
                    lambda: _items(session, ranked, ranked.unofficial_positions()[:UNOFFICIAL_SHOWN], 0),
                )
                if options.unofficial
                else []
            )
            filters = ranked.remember("filters", lambda: _filter_options(ranked))
            incomplete = int((~ranked.snapshot.complete[shown]).sum())
            unofficial_total = ranked.unofficial_total
            printed_rows = ranked.published
            keys = ranked.keys
            protocol = spec.protocol
            board_hardware = ranked.hardware
    mixed = len(board_hardware) > 1 or MIXED in board_hardware
    printed = [paper.row_out(r, keys) for r in printed_rows] if options.published and printed_rows else []
    api = f"/api/v1/leaderboards/{slug}" + (f"/sequences/{sequence}" if sequence else "")
    # the exports carry the same track, columns, hardware and blocks as the page
    query = urlencode(
        [
            *((("track", track),) if track != spec.default_track else ()),
            *(("extra", k) for k in extra_keys),
            *((("hardware", hardware),) if hardware else ()),
            *((("unofficial", "true"),) if options.unofficial else ()),
            *((("published", "false"),) if sequence is None and not options.published else ()),
        ]
    )
    export = f"{api}?{query}&" if query else f"{api}?"
    has_rows = bool(board_size or unofficial or printed)
    return render(
        request,
        "board.html",
        scenario=spec,
        sequence=sequence,
        sequences=[q.slug for q in spec.sequences],
        board_url=f"/scenarios/{slug}",
        track=track,
        tracks=[(t, page_url(request, track=None if t == spec.default_track else t, page=None)) for t in spec.tracks],
        columns=columns,
        column_groups=_column_groups(columns),
        rows=rows,
        rows_html=rows_html,
        by_hardware=by_hardware and not sort,
        filters=filters,
        chosen=chosen,
        filtered=any(chosen.values()),
        board_size=board_size,
        incomplete=incomplete,
        page=current,
        sort=BoardSort(sort or None, order, directions, request),
        per_sequence=next((c for c in columns if c.key == per_sequence), None),
        marks_third=any(c.marked_ranks >= 3 for c in columns),
        exports={"csv": f"{export}format=csv", "latex": f"{export}format=latex", "json": f"{export}format=json"}
        if has_rows
        else None,
        protocol=protocol,
        extra_choices=[(k, METRICS[k]) for k in METRICS if k not in {c.metric.key for c in spec.columns}],
        extra_keys=extra_keys,
        hardware_options=hardware_options,
        hardware=hardware,
        group=options.group,
        hardware_note=hardware_note(
            LeaderboardOut(
                scenario=slug,
                sequence=sequence,
                columns=columns,
                rows=[],
                hardware=board_hardware,
                mixed_hardware=mixed,
            )
        ),
        timing_keys=HARDWARE_DEPENDENT,
        in_progress=in_progress,
        in_progress_more=max(0, in_progress_total - len(in_progress)),
        figures=figures,
        unofficial=unofficial,
        unofficial_total=unofficial_total,
        show_unofficial=options.unofficial,
        unofficial_url=page_url(request, unofficial=None if options.unofficial else "1", page=None),
        published=printed,
        published_total=len(printed_rows),
        show_published=options.published,
        published_url=page_url(request, paper="0" if options.published else None, page=None),
        published_tables=sorted({r.table for r in printed if r.labels is not None}),
        missing=[(name, register_command(name)) for name in missing],
    )
