"""A built board's rows, ranked: the columns a view shows, its rows (one per config, track and hardware), their
ranks, marks and top-5 marks, and the API's rows of them.

- Repeats: the complete runs of one config digest on one hardware, by one submitter and shown alike, form one
  row, its numbers the mean over the runs and each cell's spread their sample standard deviation (n >= 2);
  every run stays listed (`run_ids`).
- Ranks and marks are among the official complete rows shown (a hardware filter makes a board of that machine);
  the paper's top-5 marks count the layout's columns only, so switching extra columns on moves no superscript.
  An incomplete row's means are None, so it takes no rank, mark or top-5 place; an unofficial row shows its
  numbers but takes none either.
- One row order everywhere (API, CSV, LaTeX, pages): complete rows in the paper's order (by G, then F, then
  structure and dims; external results last), then incomplete ones, fewest failed sequences first.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import numpy as np

from engine.metrics.catalog import METRICS
from engine.results import SequenceStatus
from engine.paper.published import PublishedRow
from server import ranking
from server.boards import published
from server.boards.build import MIXED, Board, Entry
from server.errors import BadRequest
from server.runs import method_view
from server.scenarios import Column, Metric, ScenarioSpec
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut, SubmissionKind

EXTRA_GROUP = "Extra"  # the group of the columns a user switches on; the paper's top-5 marks ignore it
# the catalog's columns whose value depends on the machine that ran (a board mixing hardware says so)
HARDWARE_DEPENDENT = frozenset({"tracking_ms", "mapping_ms", "total_s", "peak_memory_mb"})
# what `extra=trajectory` stands for: RPE and ATE rotation (docs/protocol.md, RPE)
EXTRA_SETS = {"trajectory": ("rpe_trans_cm", "rpe_rot_deg", "ate_rot_deg")}
PAGE_SIZE = 100  # the board JSON's default page (`limit`); the exports hold every row


def column_out(col: Column) -> MetricOut:
    m = col.metric
    return MetricOut(
        key=m.key,
        label=m.label,
        unit=m.unit,
        direction=m.direction,
        precision=m.precision,
        group=col.group,
        marked_ranks=col.marked_ranks,
    )


def extra_column(key: str) -> Column:
    spec = METRICS[key]
    metric = Metric(key=key, label=spec.label, unit=spec.unit, direction=spec.direction, precision=spec.precision)
    return Column(metric=metric, group=EXTRA_GROUP, marked_ranks=2)


def parse_extra(values: Sequence[str], spec: ScenarioSpec) -> tuple[str, ...]:
    """The extra columns asked for (`extra=a,b` or repeated, or a name of EXTRA_SETS), in catalog order.

    BadRequest names the value that is not a catalog metric; a key the layout already shows is dropped."""
    asked: set[str] = set()
    for value in values:
        for item in filter(None, (part.strip() for part in value.split(","))):
            if item in EXTRA_SETS:
                asked.update(EXTRA_SETS[item])
            elif item in METRICS:
                asked.add(item)
            else:
                known = ", ".join([*EXTRA_SETS, *METRICS])
                raise BadRequest(f"extra={item!r} is not a metric; use any of: {known}", title="Unknown column")
    shown = {c.metric.key for c in spec.columns}
    return tuple(k for k in METRICS if k in asked and k not in shown)


def _finite(value: Any) -> float | None:
    return float(value) if isinstance(value, int | float) and math.isfinite(value) else None


def board_means(
    per_sequence: Mapping[str, Mapping[str, Any] | None], wanted: Sequence[str], keys: Sequence[str]
) -> dict[str, float | None] | None:
    """A run's numbers on a board: the mean of each metric over `wanted` (server.ranking), or None unless each
    of them succeeded (`per_sequence` holds a succeeded sequence's summary, None for a failed or diverged one)."""
    summaries = [per_sequence.get(slug) for slug in wanted]
    if any(summary is None for summary in summaries):
        return None
    return ranking.mean_over_sequences([{k: _finite(s.get(k)) for k in keys} for s in summaries if s], keys)


class Cell(NamedTuple):
    value: float | None
    rank: int | None
    mark: Literal["best", "second", "third"] | None
    spread: float | None


@dataclass(slots=True)  # 10,000 per board: a frozen dataclass sets each field the slow way
class RankedRow:
    """One row of a view: the runs of one config on the board's track and one hardware (or a single run), their
    mean per column, its spread, ranks and the top-5 mark."""

    entries: list[Entry]  # oldest first
    values: dict[str, float | None]  # the view's columns: the mean over the runs
    spread: dict[str, float | None]
    ranks: dict[str, int | None]
    top_mark: int | None
    published: PublishedRow | None  # the paper's row of the same F x G, where the board shows them

    @property
    def entry(self) -> Entry:
        """The latest run: the row's name, links and identity."""
        return self.entries[-1]

    @property
    def n(self) -> int:
        return len(self.entries)

    def cell(self, key: str, column: ranking.RankColumn) -> Cell:
        rank = self.ranks[key]
        mark = ranking.marks({key: rank}, [column])[key]
        return Cell(self.values[key], rank, mark, self.spread[key])  # type: ignore[arg-type]


KEPT_DERIVED = 16  # derived things a view keeps (each may hold a list of every row)
_keeping = threading.Lock()


def keep(store: dict, key: Any, make: Callable[[], Any], kept: int) -> Any:
    """store[key], made (outside the lock) where missing; the oldest entry leaves a full store."""
    with _keeping:
        found = store.get(key)
    if found is None:
        found = make()
        with _keeping:
            if len(store) >= kept:
                store.pop(next(iter(store)))
            store[key] = found
    return found


@dataclass(frozen=True)
class View:
    """A board with its columns chosen and its rows ranked, in the board's order."""

    board: Board
    columns: list[Column]
    rows: list[RankedRow]  # official: complete rows, then incomplete ones
    unofficial: list[RankedRow]  # shown apart, never ranked
    published: list[PublishedRow]  # the paper's printed rows for this board
    hardware: list[str]  # the distinct hardware of the rows
    derived: dict[Any, Any] = field(default_factory=dict, compare=False, repr=False)

    def remember(self, key: Any, make: Callable[[], Any]) -> Any:
        """What a reader derives from this view (a page's sorted rows), made once while the view is cached."""
        return keep(self.derived, key, make, KEPT_DERIVED)

    @property
    def keys(self) -> list[str]:
        return [c.metric.key for c in self.columns]

    @property
    def rank_columns(self) -> list[ranking.RankColumn]:
        return rank_columns(self.columns)


def rank_columns(columns: Sequence[Column]) -> list[ranking.RankColumn]:
    return [ranking.RankColumn(c.metric.key, c.metric.direction, c.metric.precision, c.marked_ranks) for c in columns]


def row_order(row: RankedRow) -> tuple:
    """The one row order (module docstring)."""
    e = row.entry
    identity = (1, ()) if e.labels is None else (0, e.labels.paper_order())
    return (len(e.failed), *identity, row.entries[0].created_at, e.run_id)


def _group_ids(entries: Sequence[Entry]) -> np.ndarray:
    """Per entry, its row: complete runs of one config digest on one hardware by one submitter, shown alike
    (public or anonymous: a row never names what one of its runs hides), share one; any other run has its own."""
    ids: dict[tuple, int] = {}
    out = np.empty(len(entries), dtype=np.int64)
    for i, e in enumerate(entries):
        repeat = (e.config_digest, e.hardware, e.plugins, e.submitter, e.visibility)
        key = repeat if e.complete and e.config_digest else ("run", e.run_id)
        out[i] = ids.setdefault(key, len(ids))
    return out


def _group_stats(means: np.ndarray, groups: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Per row, the mean of its runs' means and their sample standard deviation (NaN for one run, and where any
    run lacks the value)."""
    runs = np.bincount(groups, minlength=count).astype(np.float64)
    missing = np.bincount(groups, weights=np.isnan(means).astype(np.float64), minlength=count) > 0
    filled = np.where(np.isnan(means), 0.0, means)
    mean = np.bincount(groups, weights=filled, minlength=count) / np.maximum(runs, 1)
    squares = np.bincount(groups, weights=(filled - mean[groups]) ** 2, minlength=count)
    with np.errstate(invalid="ignore", divide="ignore"):
        spread = np.where(runs > 1, np.sqrt(squares / (runs - 1)), math.nan)
    mean[missing] = math.nan
    spread[missing] = math.nan
    return mean, spread


def _nullable(values: np.ndarray) -> list[float | None]:
    return [None if math.isnan(v) else v for v in values.tolist()]


def view(board: Board, extra: Sequence[str] = (), hardware: str | None = None) -> View:
    """The board with the layout's columns plus `extra` (catalog keys), over every run or one hardware's, its
    runs grouped into rows and the official complete rows ranked."""
    columns = [*board.spec.columns, *(extra_column(k) for k in extra)]
    keys = [c.metric.key for c in columns]
    entries = [e for e in board.entries if hardware is None or e.hardware == hardware]
    groups = _group_ids(entries)
    count = int(groups.max()) + 1 if len(entries) else 0
    members: list[list[Entry]] = [[] for _ in range(count)]
    for e, g in zip(entries, groups.tolist()):
        members[g].append(e)
    shown = np.array([e.index for e in entries], dtype=np.int64)
    stats = [_group_stats(board.means(k)[shown], groups, count) for k in keys]
    lead = [m[-1] for m in members]
    ranked = np.array([e.official and e.complete for e in lead], dtype=bool)

    rank_cols = rank_columns(columns)
    # column by column, in numpy: the ranks of the ranked rows' means (0 = unranked)
    column_ranks = [
        np.where(ranked, ranking.rank_array(np.where(ranked, mean, math.nan), c.direction, c.precision), 0)
        for (mean, _), c in zip(stats, rank_cols)
    ]
    layout = [i for i, col in enumerate(columns) if col.group != EXTRA_GROUP]
    tops = ranking.top_marks_array(
        np.array([column_ranks[i] for i in layout], dtype=np.int64).reshape(len(layout), count).T,
        [rank_cols[i].marked_ranks for i in layout],
    ).tolist()
    mean_lists = [_nullable(mean) for mean, _ in stats]
    spread_lists = [_nullable(spread) for _, spread in stats]
    rank_lists = [[None if r == 0 else r for r in r_col.tolist()] for r_col in column_ranks]

    def per_row(lists: list[list]) -> list[dict]:
        return [dict(zip(keys, row)) for row in zip(*lists)] if keys else [{} for _ in range(count)]

    printed = published.rows_for(board.spec.slug, board.sequence, board.track)
    rows = [
        RankedRow(m, v, s, r, t or None, published.matching(printed, m[-1].labels))
        for m, v, s, r, t in zip(members, per_row(mean_lists), per_row(spread_lists), per_row(rank_lists), tops)
    ]
    rows.sort(key=row_order)
    official = [r for r in rows if r.entry.official]
    unofficial = [r for r in rows if not r.entry.official]
    return View(board, columns, official, unofficial, printed, sorted({e.hardware for e in entries}))


def row_out(board_view: View, row: RankedRow) -> LeaderboardRow:
    e = row.entry
    cells = {}
    for c in board_view.rank_columns:
        cell = row.cell(c.key, c)
        paper = None if row.published is None else row.published.values.get(c.key)
        diff = None if paper is None or cell.value is None else cell.value - paper
        # built from the board's own checked values: model_construct skips validating them again, row by row
        cells[c.key] = LeaderboardCell.model_construct(
            value=cell.value, rank=cell.rank, mark=cell.mark, spread=cell.spread, published=paper, vs_published=diff
        )
    submitter, method = method_view(e.visibility, e.submitter, e.authors, e.paper_url, e.code_url, sees_all=False)
    return LeaderboardRow.model_construct(
        source="measured",
        run_id=e.run_id,
        run_ids=[x.run_id for x in row.entries],
        n=row.n,
        submission_id=e.submission_id,
        method_name=e.method_name,
        kind=SubmissionKind(e.kind),
        submitter=submitter,
        method=method,
        labels=published.method_labels(e.labels),
        track=board_view.board.track,
        official=e.official,
        unofficial_reasons=e.unofficial_reasons(),
        protocol_changes=list(e.protocol_changes),
        published_row=None if row.published is None else f"{published.table_name(row.published)}, {row.published.row}",
        top_mark=row.top_mark,
        cells=cells,
        per_sequence=_per_sequence(board_view, row),
        sequence_status={slug: SequenceStatus(status) for slug, status in e.sequence_status.items()},
        complete=e.complete,
        diverged=[slug for slug, status in e.sequence_status.items() if status == SequenceStatus.DIVERGED],
        created_at=row.entries[0].created_at,
        protocol=e.protocol,
        hardware=e.hardware,
        plugins=plugin_versions(e.plugins),
    )


def plugin_versions(label: str | None) -> dict[str, str]:
    """plugin key -> version of a row's plugins label (engine.provenance.Provenance.plugins_label); a row whose
    sequences ran different versions shows {"mixed": "mixed"}."""
    if label is None:
        return {}
    if label == MIXED:
        return {MIXED: MIXED}
    return dict(part.split(" ", 1) for part in label.split(", "))


def _per_sequence(board_view: View, row: RankedRow) -> dict[str, dict[str, float | None]]:
    """Per sequence, the mean over the row's runs (a sequence where any run lacks a value: None)."""
    runs = [board_view.board.per_sequence(e, board_view.keys) for e in row.entries]
    if len(runs) == 1:
        return runs[0]
    out: dict[str, dict[str, float | None]] = {}
    for slug in runs[0]:
        out[slug] = {}
        for key in board_view.keys:
            values = [r[slug][key] for r in runs]
            out[slug][key] = None if any(v is None for v in values) else float(np.mean(values))  # type: ignore[arg-type]
    return out


def board_out(
    board_view: View,
    offset: int = 0,
    limit: int | None = None,
    *,
    unofficial: bool = False,
    published_rows: bool = True,
    missing_datasets: Sequence[str] = (),
) -> LeaderboardOut:
    """The ranked rows offset .. offset + limit of a view (all of them without a limit) as the API returns them,
    with the unofficial rows when asked for and the paper's printed rows unless hidden."""
    board = board_view.board
    shown = board_view.rows[offset : None if limit is None else offset + limit]
    return LeaderboardOut(
        scenario=board.spec.slug,
        sequence=board.sequence,
        track=board.track,
        tracks=list(board.spec.tracks),
        protocol=board.spec.protocol,
        available=not missing_datasets,
        missing_datasets=list(missing_datasets),
        columns=[column_out(c) for c in board_view.columns],
        rows=[row_out(board_view, r) for r in shown],
        total=len(board_view.rows),
        offset=offset,
        limit=limit,
        unofficial=[row_out(board_view, r) for r in board_view.unofficial] if unofficial else [],
        unofficial_total=len(board_view.unofficial),
        published=[published.row_out(r, board_view.keys) for r in board_view.published] if published_rows else [],
        hardware=board_view.hardware,
        mixed_hardware=len(board_view.hardware) > 1 or MIXED in board_view.hardware,
    )
