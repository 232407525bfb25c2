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
import numpy as np

from server.boards.build import MIXED
from server.boards.live import LiveView
from server.boards.view import column_out, parse_extra, row_out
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


@dataclass
class FigureRows:
    """What the figures draw of a board: the rows each one shows (as the JSON API returns them, in the board's
    order) and how many rows have the values they plot."""

    board: LeaderboardOut  # columns and the rows some figure shows
    total: int  # the board's official rows
    counts: dict[str, int]  # figure -> rows with its values
    picks: dict[str, list[int]]  # figure -> the run ids (row names) it shows, in its order
    key: tuple  # what it was made of: the figures drawn from it are kept under it


def _best(live: LiveView, positions: np.ndarray, key: str, n: int) -> np.ndarray:
    """The positions of the n best rows by `key` (ties in the board's order), best first: those up to the n-th
    best value found in linear time, then sorted."""
    values = live.snapshot.take(f"value:{key}", positions)
    direction = next(c.metric.direction for c in live.columns if c.metric.key == key)
    signed = values if direction == "lower" else -values
    if len(signed) > n:
        nth = np.partition(signed, n - 1)[n - 1]
        keep = signed <= nth
        positions, signed = positions[keep], signed[keep]
    return positions[np.lexsort((positions, signed))][:n]


def figure_rows(session: Session, live: LiveView, metric: str, runs: Sequence[int] = ()) -> FigureRows:
    """The rows the figures draw (made once per board epoch): the MAX_POINTS best by ATE with a tracking time,
    the MAX_BARS best by Acc, and the chosen runs or the PER_SEQUENCE_RUNS best by `metric`."""

    def make() -> FigureRows:
        at = live.official_positions()
        values = live.snapshot.values
        both = at[np.isfinite(values["ate_cm"][at]) & np.isfinite(values["tracking_ms"][at])]
        with_acc = at[np.isfinite(values["acc_cm"][at])]
        with_metric = at[np.isfinite(values[metric][at])]
        picks = {
            "tradeoff": np.sort(_best(live, both, "ate_cm", MAX_POINTS)),
            "acc-comp": np.sort(_best(live, with_acc, "acc_cm", MAX_BARS)),
        }
        if runs:
            leads = live.snapshot.take("lead", at)
            absent = [str(r) for r in runs if r not in set(leads.tolist())]
            if absent:
                raise BadRequest(
                    f"run={','.join(absent)} is not on this board; choose runs from its rows", title="Unknown run"
                )
            place = dict(zip(leads.tolist(), at.tolist()))
            picks["per-sequence"] = np.array([place[r] for r in dict.fromkeys(runs)], dtype=np.int64)
        else:
            picks["per-sequence"] = _best(live, with_metric, metric, PER_SEQUENCE_RUNS)
        shown = np.unique(np.concatenate(list(picks.values())))
        counts = {"tradeoff": len(both), "acc-comp": len(with_acc), "per-sequence": len(with_metric)}
        # what the figures draw changes only with these rows (their ids and versions) and the counts
        snapshot = live.snapshot
        versions = (tuple(snapshot.take("id", shown).tolist()), tuple(snapshot.take("row_version", shown).tolist()))
        key = (
            "figure-rows",
            *versions,
            tuple(tuple(snapshot.take("id", found).tolist()) for found in picks.values()),
            tuple(counts.values()),
            live.total,
            tuple(live.hardware),
            tuple(live.keys),
            live.hardware_filter,
            metric,
            tuple(runs),
        )
        return snapshot.memo(key, lambda: _figure_rows(session, live, shown, versions, picks, counts, key))

    return live.remember(("figure-rows", metric, tuple(runs)), make)


def _figure_rows(
    session: Session,
    live: LiveView,
    shown: np.ndarray,
    versions: tuple[tuple[int, ...], tuple[int, ...]],
    picks: dict[str, np.ndarray],
    counts: dict[str, int],
    key,
) -> FigureRows:
    """FigureRows of the rows at `shown` (built from their runs; `versions`: their ids and versions). The figures
    draw the rows' values and names, never their ranks, so the rows as built are kept while they are the same
    rows at the same versions."""
    built_key = ("figure-row-out", *versions, tuple(live.keys), live.hardware_filter)

    def build() -> list[LeaderboardRow]:
        return [row_out(page, r) for page, r in live.rows(session, shown)]

    rows = live.snapshot.memo(built_key, build)
    by_place = dict(zip(shown.tolist(), rows))
    board = LeaderboardOut(
        scenario=live.spec.slug,
        sequence=live.sequence,
        track=live.track,
        tracks=list(live.spec.tracks),
        protocol=live.spec.protocol,
        columns=[column_out(c) for c in live.columns],
        rows=rows,
        total=live.total,
        offset=0,
        limit=None,
        hardware=live.hardware,
        mixed_hardware=len(live.hardware) > 1 or MIXED in live.hardware,
    )
    chosen = {name: [by_place[p].run_id for p in found.tolist()] for name, found in picks.items()}
    return FigureRows(board, live.total, counts, chosen, key)


def _picked(figure: FigureRows, name: str) -> list[LeaderboardRow]:
    by_run = {row.run_id: row for row in figure.board.rows}
    return [by_run[r] for r in figure.picks[name]]


def _column(board: LeaderboardOut, key: str) -> MetricOut:
    return next(c for c in board.columns if c.key == key)


def _axis(column: MetricOut) -> str:
    return f"{column.label} [{column.unit}]"


def _hardware_caption(board: LeaderboardOut) -> str:
    return f"Timings from different hardware: {'; '.join(board.hardware)}." if board.mixed_hardware else ""


def tradeoff(figure: FigureRows) -> str:
    """ATE against tracking time per frame, one point per run that has both; coloured by G."""
    board = figure.board
    ate, tracking = _column(board, "ate_cm"), _column(board, "tracking_ms")
    shown = _picked(figure, "tradeoff")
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
    plotted = figure.counts["tradeoff"]
    missing = figure.total - plotted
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


def acc_comp(figure: FigureRows) -> str:
    """Two panels, Acc and Comp%, with one group of bars per G and one bar per run, coloured by its F, in the
    paper's order (engine.labels: G, then F; external results last)."""
    board = figure.board
    groups: dict[str, list[tuple[LeaderboardRow, str]]] = {}
    shown = _picked(figure, "acc-comp")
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
    with_acc = figure.counts["acc-comp"]
    caption = f"The {len(shown)} best of {with_acc} runs by Acc." if len(shown) < with_acc else ""
    return bars(panels, title=f"{board.scenario}: Acc and Comp% per ℱ, grouped by 𝒢", caption=caption)


def per_sequence(figure: FigureRows, sequences: Sequence[str], metric: str, runs: Sequence[int] = ()) -> str:
    """One group per sequence, one bar per run (coloured by run): the runs chosen, else the best by their mean."""
    board = figure.board
    column = _column(board, metric)
    rows = _picked(figure, "per-sequence")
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
    shown = "" if runs else f"The best {len(rows)} of {figure.total} runs by their mean. "
    panel = Panel(_axis(column), groups, note=f"{column.direction} is better", value_precision=column.precision)
    return bars([panel], title=f"{board.scenario}: {column.label} per sequence", caption=shown.strip())


@dataclass
class Figure:
    name: str
    svg: str
    url: str  # its SVG route, with the board's query


def draw(
    name: str, figure: FigureRows, sequences: Sequence[str], metric: str = DEFAULT_METRIC, runs: Sequence[int] = ()
) -> str:
    if name == "tradeoff":
        return tradeoff(figure)
    if name == "acc-comp":
        return acc_comp(figure)
    return per_sequence(figure, sequences, metric, runs)


def figure_extra(where: FigureBoard, metric: str) -> tuple[str, ...]:
    """The board's extra columns the figures read (where the layout lacks them)."""
    return parse_extra([",".join((*NEEDED, metric))], where.spec)


def check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise BadRequest(f"metric={metric!r} is not a metric; use one of: {', '.join(METRICS)}", title="Unknown metric")


def board_figures(svc: Services, session: Session, where: FigureBoard, metric: str = DEFAULT_METRIC) -> list[Figure]:
    """Every figure of the board page (the per-sequence one of `metric`), with its export URL; drawn once per
    board build. None where the board has no ranked row (no empty figure is drawn)."""
    with svc.boards.reading(
        session, where.spec, where.sequence, where.track, figure_extra(where, metric), where.hardware
    ) as live:
        if not live.total:
            return []
        figure = figure_rows(session, live, metric)
        out = []
        for name in FIGURES:
            query = where.query(metric if name == "per-sequence" else None)
            url = f"/scenarios/{where.spec.slug}/figures/{name}.svg" + (f"?{urlencode(query)}" if query else "")
            svg = live.snapshot.memo((figure.key, name), partial(draw, name, figure, where.sequences, metric))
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
        extra = figure_extra(where, metric)
        with svc.boards.reading(session, spec, where.sequence, where.track, extra, where.hardware) as live:
            svg = draw(figure, figure_rows(session, live, metric, run), where.sequences, metric, run)
    return Response(
        svg,
        media_type="image/svg+xml",
        headers={"Content-Disposition": f'inline; filename="{slug}-{figure}.svg"'},
    )
