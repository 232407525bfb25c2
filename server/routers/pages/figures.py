"""A board's figures as SVG (docs/rest.md, "Board figures"), drawn by server/svg.py:

- `tradeoff`: ATE against tracking time per frame, one point per run: the accuracy/speed trade-off the paper
  discusses beside Tables 3 and 4 (section 5), with the runs no other beats on both joined as the front;
- `acc-comp`: Acc and Comp% per representation F, grouped by rendering function G (the paper's reconstruction
  columns as bars, in its row order);
- `per-sequence`: one metric per sequence for the board's runs (the best PER_SEQUENCE_RUNS by its mean, or the
  runs chosen).

They are built from the board as the JSON API returns it (`LeaderboardOut`: columns, rows with cells, labels
and per_sequence), so how the rows are built does not concern them.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial
from typing import Annotated
from urllib.parse import urlencode

from fastapi import APIRouter, Query
from fastapi.responses import Response
from sqlalchemy.orm import Session

from server.db import session_scope
from server.deps import ServicesDep
from server.errors import BadRequest, NotFound
from server.boards.view import View, board_out, parse_extra
from engine.labels import FIELD_ORDER, RENDERER_ORDER, position
from engine.metrics.catalog import METRICS
from server.routers.pages.common import EXTERNAL, identity, page_track, unknown_scenario
from server.scenarios import ScenarioSpec
from server.schemas import LeaderboardOut, LeaderboardRow, MetricOut
from server.services import Services
from server.svg import Bar, BarGroup, Panel, Point, bars, scatter, wants_log

FIGURES = ("tradeoff", "acc-comp", "per-sequence")
NEEDED = ("ate_cm", "tracking_ms", "acc_cm", "comp_ratio")  # asked as extra columns where the layout lacks them
DEFAULT_METRIC = "ate_cm"
PER_SEQUENCE_RUNS = 10
MAX_CHOSEN_RUNS = 20
# a figure stays readable (and the board page small) on a board of thousands: the best runs by ATE / Acc
MAX_POINTS = 300
MAX_BARS = 60

router = APIRouter(include_in_schema=False)


@dataclass(frozen=True)
class FigureBoard:
    """Which board the figures draw: a scenario's or one sequence's, on one track and hardware."""

    spec: ScenarioSpec
    sequence: str | None
    track: str
    hardware: str | None

    @property
    def sequences(self) -> list[str]:
        return [self.sequence] if self.sequence else [q.slug for q in self.spec.sequences]

    def query(self, metric: str | None) -> list[tuple[str, str]]:
        """The figure route's query for this board (and the per-sequence figure's metric)."""
        return [
            *((("sequence", self.sequence),) if self.sequence else ()),
            *((("track", self.track),) if self.track != self.spec.default_track else ()),
            *((("hardware", self.hardware),) if self.hardware else ()),
            *((("metric", metric),) if metric else ()),
        ]


def figure_view(svc: Services, session: Session, where: FigureBoard, metric: str = DEFAULT_METRIC) -> View:
    """The cached board view the figures read, with the metrics they draw switched on: a sequence's board draws
    that sequence's numbers."""
    extra = parse_extra([",".join((*NEEDED, metric))], where.spec)
    return svc.boards.view(session, where.spec, where.sequence, where.track, extra, where.hardware or None)


def figure_board(view: View) -> LeaderboardOut:
    """The view as the JSON API returns it, made once per board build (every row: seconds at 10,000 runs)."""
    return view.remember("figure-board", lambda: board_out(view))


def best_rows(board: LeaderboardOut, key: str, n: int) -> list[LeaderboardRow]:
    """The rows with a value of `key`, at most the n best of them by its direction, in the board's order."""
    column = _column(board, key)
    present = [row for row in board.rows if row.cells[key].value is not None]
    if len(present) <= n:
        return present
    ranked = sorted(present, key=lambda row: row.cells[key].value, reverse=column.direction == "higher")  # type: ignore[arg-type,return-value]
    kept = {row.run_id for row in ranked[:n]}
    return [row for row in present if row.run_id in kept]


def _column(board: LeaderboardOut, key: str) -> MetricOut:
    return next(c for c in board.columns if c.key == key)


def _axis(column: MetricOut) -> str:
    return f"{column.label} [{column.unit}]"


def _hardware_caption(board: LeaderboardOut) -> str:
    return f"Timings from different hardware: {'; '.join(board.hardware)}." if board.mixed_hardware else ""


def tradeoff(board: LeaderboardOut) -> str:
    """ATE against tracking time per frame, one point per run that has both; coloured by G."""
    ate, tracking = _column(board, "ate_cm"), _column(board, "tracking_ms")
    both = [row for row in board.rows if row.cells["tracking_ms"].value is not None]
    shown = best_rows(board.model_copy(update={"rows": both}), "ate_cm", MAX_POINTS)
    points = [
        Point(
            row.cells["tracking_ms"].value,  # type: ignore[arg-type]
            row.cells["ate_cm"].value,  # type: ignore[arg-type]
            row.method_name,
            identity(row.labels).g_label,
            row.run_id,
        )
        for row in shown
    ]
    log = wants_log([p.x for p in points])
    plotted = sum(row.cells["ate_cm"].value is not None for row in both)
    missing = len(board.rows) - plotted
    caption = " ".join(
        filter(
            None,
            [
                f"The {len(points)} best of {plotted} runs by ATE." if len(points) < plotted else "",
                f"{missing} runs without ATE or tracking time are not shown." if missing else "",
                _hardware_caption(board),
            ],
        )
    )
    return scatter(
        points,
        title=f"{board.scenario}: ATE against tracking time (lower left is better)",
        x_label=_axis(tracking) + (" per frame, log scale" if log else " per frame"),
        y_label=_axis(ate),
        x_log=log,
        caption=caption,
    )


def acc_comp(board: LeaderboardOut) -> str:
    """Two panels, Acc and Comp%, with one group of bars per G and one bar per run, coloured by its F, in the
    paper's order (engine.labels: G, then F; external results last)."""
    groups: dict[str, list[tuple[LeaderboardRow, str]]] = {}
    shown = best_rows(board, "acc_cm", MAX_BARS)
    for row in shown:
        who = identity(row.labels)
        groups.setdefault(who.g_label, []).append((row, who.f_label))
    ordered = sorted(groups.items(), key=lambda kv: (kv[0] == EXTERNAL, position(RENDERER_ORDER, kv[0]), kv[0]))
    panels = []
    for key in ("acc_cm", "comp_ratio"):
        column = _column(board, key)
        panel_groups = []
        for g, members in ordered:
            members = sorted(members, key=lambda m: (position(FIELD_ORDER, m[1]), m[1], m[0].run_id))
            panel_groups.append(
                BarGroup(
                    g, [Bar(row.cells[key].value, f, f"{row.method_name} ({f})", row.run_id) for row, f in members]
                )
            )
        panels.append(
            Panel(
                _axis(column),
                panel_groups,
                note=f"{column.direction} is better",
                value_precision=column.precision,
                extra={"metric": key},
            )
        )
    with_acc = sum(row.cells["acc_cm"].value is not None for row in board.rows)
    caption = f"The {len(shown)} best of {with_acc} runs by Acc." if len(shown) < with_acc else ""
    return bars(panels, title=f"{board.scenario}: Acc and Comp% per ℱ, grouped by 𝒢", caption=caption)


def chosen_rows(board: LeaderboardOut, metric: str, runs: Sequence[int]) -> list[LeaderboardRow]:
    """The rows asked for by run id (each must be on the board), else the best PER_SEQUENCE_RUNS by `metric`."""
    if runs:
        by_id = {row.run_id: row for row in board.rows}
        absent = [str(r) for r in runs if r not in by_id]
        if absent:
            raise BadRequest(
                f"run={','.join(absent)} is not on this board; choose runs from its rows", title="Unknown run"
            )
        return [by_id[r] for r in dict.fromkeys(runs)]
    column = _column(board, metric)
    present = [row for row in board.rows if row.cells[metric].value is not None]
    present.sort(key=lambda row: row.cells[metric].value, reverse=column.direction == "higher")  # type: ignore[arg-type,return-value]
    return present[:PER_SEQUENCE_RUNS]


def per_sequence(board: LeaderboardOut, sequences: Sequence[str], metric: str, runs: Sequence[int] = ()) -> str:
    """One group per sequence, one bar per run (coloured by run)."""
    column = _column(board, metric)
    rows = chosen_rows(board, metric, runs)
    groups = [
        BarGroup(
            sequence,
            [
                Bar(
                    row.per_sequence.get(sequence, {}).get(metric),
                    f"{row.method_name} #{row.run_id}",
                    row.method_name,
                    row.run_id,
                )
                for row in rows
            ],
        )
        for sequence in sequences
    ]
    shown = "" if runs else f"The best {len(rows)} of {len(board.rows)} runs by their mean. "
    panel = Panel(_axis(column), groups, note=f"{column.direction} is better", value_precision=column.precision)
    return bars([panel], title=f"{board.scenario}: {column.label} per sequence", caption=shown.strip())


@dataclass
class Figure:
    name: str
    svg: str
    url: str  # its SVG route, with the board's query


def draw(
    name: str, board: LeaderboardOut, sequences: Sequence[str], metric: str = DEFAULT_METRIC, runs: Sequence[int] = ()
) -> str:
    if name == "tradeoff":
        return tradeoff(board)
    if name == "acc-comp":
        return acc_comp(board)
    return per_sequence(board, sequences, metric, runs)


def check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise BadRequest(f"metric={metric!r} is not a metric; use one of: {', '.join(METRICS)}", title="Unknown metric")


def board_figures(svc: Services, session: Session, where: FigureBoard, metric: str = DEFAULT_METRIC) -> list[Figure]:
    """Every figure of the board page (the per-sequence one of `metric`), with its export URL; drawn once per
    board build. None where the board has no ranked row (no empty figure is drawn)."""
    view = figure_view(svc, session, where, metric)
    if not view.rows:
        return []
    out = []
    for name in FIGURES:
        query = where.query(metric if name == "per-sequence" else None)
        url = f"/scenarios/{where.spec.slug}/figures/{name}.svg" + (f"?{urlencode(query)}" if query else "")
        svg = view.remember(("figure", name, metric), partial(draw, name, figure_board(view), where.sequences, metric))
        out.append(Figure(name, svg, url))
    return out


@router.get("/scenarios/{slug}/figures/{figure}.svg", response_class=Response)
def board_figure(
    svc: ServicesDep,
    slug: str,
    figure: str,
    metric: Annotated[str, Query(max_length=64)] = DEFAULT_METRIC,
    run: Annotated[list[int], Query(max_length=MAX_CHOSEN_RUNS)] = [],  # noqa: B006 (FastAPI copies query defaults)
    hardware: Annotated[str, Query(max_length=300)] = "",
    sequence: Annotated[str, Query(max_length=64)] = "",
    track: Annotated[str, Query(max_length=16)] = "",
) -> Response:
    """One figure of a scenario's board (or, with `sequence`, of that sequence's board) as image/svg+xml;
    `metric` and `run` choose the per-sequence bars, `hardware` and `track` the runs as on the board."""
    spec = svc.manifest.get(slug)
    if spec is None:
        raise unknown_scenario(svc, slug)
    if figure not in FIGURES:
        raise NotFound(f"no figure {figure!r}; the figures are: {', '.join(FIGURES)}", title="Unknown figure")
    if sequence and spec.sequence(sequence) is None:
        raise NotFound(f"scenario {slug!r} has no sequence {sequence!r}", title="Unknown sequence")
    check_metric(metric)
    where = FigureBoard(spec, sequence or None, page_track(spec, track), hardware or None)
    with session_scope(svc.factory) as session:
        view = figure_view(svc, session, where, metric)
    return Response(
        draw(figure, figure_board(view), where.sequences, metric, run),
        media_type="image/svg+xml",
        headers={"Content-Disposition": f'inline; filename="{slug}-{figure}.svg"'},
    )
