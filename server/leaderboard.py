"""Leaderboards: the current runs of a scenario or of one of its sequences, ranked by server.ranking, rendered
as JSON/CSV/LaTeX.

A board is built once per scenario (or sequence) from two queries (`build_board`: SQLAlchemy Core, no ORM or
pydantic object per run): its runs, and its results' board columns (protocol, hardware, one per metric); the
layout's metrics are read then, any other one (`Board.load`) when a view first asks for it;
`view` picks its columns (the layout's, plus extra ones a user switches on) and its rows (all, or one
hardware's) and ranks them; `board_out` turns a page of a view into the API's LeaderboardOut. `BoardCache` is
the one cache of built boards, their views and renderings; the API and the pages both read through it.

Robustness (docs/rest.md, "Leaderboards and downloads"): a run with a stored result on every sequence of the board is on
it, complete when every one of them succeeded. A failed or diverged sequence gives no numbers to the board
(its cells say fail; a diverged sequence's numbers stay on the run page); an incomplete run has no means,
ranks or marks and comes after every complete run, fewest failed sequences first.
"""

from __future__ import annotations

import csv
import io
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from datetime import datetime
from typing import Any, Literal, NamedTuple

import numpy as np
from sqlalchemy import JSON, Select, select, type_coerce
from sqlalchemy.orm import Session

from engine.labels import describe
from engine.metrics.catalog import METRICS
from engine.provenance import Provenance, hardware_label
from engine.results import SequenceStatus
from server import models, ranking
from server.lifecycle import ON_BOARDS, RANKED
from server.errors import BadRequest
from server.runs import method_view
from server.scenarios import Column, Metric, ScenarioSpec
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut, SubmissionKind

BoardFormat = Literal["json", "csv", "latex"]
EXTRA_GROUP = "Extra"  # the group of the columns a user switches on; the paper's top-5 marks ignore it
# the catalog's columns whose value depends on the machine that ran (a board mixing hardware says so)
HARDWARE_DEPENDENT = frozenset({"tracking_ms", "mapping_ms", "total_s", "peak_memory_mb"})
MIXED = "mixed"  # a run whose sequences disagree (on hardware or protocol)
UNRECORDED = "unrecorded"  # results stored before provenance / protocols were recorded
FAIL = "fail"  # what an export's cell says where a sequence failed or diverged
# what `extra=trajectory` stands for: the RPE and ATE rotation columns (docs/protocol.md, RPE)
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


def hardware_of(labels: Sequence[str | None]) -> str:
    """A run's hardware from its sequences' (Provenance.hardware, None where unrecorded): theirs if they agree,
    else "mixed"."""
    found = {UNRECORDED if label is None else label for label in labels} or {UNRECORDED}
    return found.pop() if len(found) == 1 else MIXED


def hardware_label_of(provenance: Provenance | Mapping[str, Any] | None) -> str | None:
    """The hardware label of a sequence's provenance (a Provenance, or the dict a stored summary holds)."""
    if provenance is None:
        return None
    if isinstance(provenance, Provenance):
        return provenance.hardware()
    return hardware_label(provenance["device"], provenance["cpu_model"], provenance["threads"])


def protocol_of(protocols: Sequence[str | None]) -> str:
    """A run's evaluation protocol: its sequences' if they agree, else "mixed"."""
    found = {UNRECORDED if p is None else p for p in protocols} or {UNRECORDED}
    return found.pop() if len(found) == 1 else MIXED


def describe_config(config: Mapping[str, Any] | None) -> dict[str, str]:
    """G, F and structure of an engine config in the paper's words (engine.labels), plus the grid's dims;
    empty for external results, which have no config."""
    if not config:
        return {}
    labels = describe(dict(config))
    out = {"renderer": labels.renderer, "representation": labels.field, "structure": labels.structure}
    field = config.get("field") or {}
    if "feature_dim" in field and "levels" in field:
        out["dims"] = f"{field['feature_dim']}x{field['levels']}"
    return out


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


# ------------------------------------------------------------------------------------------------ building


def board_version(session: Session) -> int:
    """The boards' cache key: the board epoch, which the database advances in the transaction of every change
    a board depends on (a run finishing, rerun, cancelled or published: models.BoardEpoch), so it is exact on
    every backend and costs one primary-key read however many runs there are."""
    return session.execute(select(models.BoardEpoch.n).where(models.BoardEpoch.id == 1)).scalar_one()


@dataclass(slots=True)  # 10,000 per board: a frozen dataclass sets each field the slow way
class Entry:
    """A run on a built board: who it is and how each of the board's sequences ended; its numbers are row
    `index` of the board's metric arrays."""

    index: int
    run_id: int
    submission_id: int
    method_name: str
    kind: str
    labels: dict[str, str]
    created_at: datetime
    sequence_status: dict[str, str]  # slug -> engine.results.SequenceStatus
    failed: tuple[str, ...]  # the sequences that failed or diverged, in the board's order
    protocol: str
    hardware: str
    # who made the method, as stored: row_out shows it as server.runs.method_view lets visitors see it
    visibility: str
    submitter: str
    authors: str
    paper_url: str | None
    code_url: str | None

    @property
    def complete(self) -> bool:
        return not self.failed


@dataclass
class Board:
    """A scenario's (or one sequence's) runs and, per catalog metric, a [runs, sequences] array of their values
    (NaN where a sequence did not succeed or has no value). The layout's metrics are read when the board is
    built; another metric (an extra column) is read by `load` when a view first asks for it, once per build."""

    spec: ScenarioSpec
    sequence: str | None
    entries: list[Entry]  # by run id
    _values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    _means: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    @property
    def sequences(self) -> list[str]:
        return board_sequences(self.spec, self.sequence)

    def load(self, session: Session, keys: Sequence[str]) -> None:
        """Read the metrics of `keys` not read yet (one query for all of them)."""
        missing = [k for k in keys if k not in self._values]
        if missing:
            self._values.update(read_metrics(session, self.spec, self.sequence, missing, self.entries))

    def values(self, key: str) -> np.ndarray:
        """[runs, sequences] of one loaded metric."""
        return self._values[key]

    def means(self, key: str) -> np.ndarray:
        """Per entry, the metric's mean over the board's sequences; NaN for an incomplete run, or where any
        sequence lacks a finite value."""
        found = self._means.get(key)
        if found is None:
            found = ranking.mean_array(self.values(key))
            self._means[key] = found
        return found

    def per_sequence(self, entry: Entry, keys: Sequence[str]) -> dict[str, dict[str, float | None]]:
        columns = {k: self.values(k)[entry.index].tolist() for k in keys}
        return {
            slug: {k: None if math.isnan(columns[k][j]) else columns[k][j] for k in keys}
            for j, slug in enumerate(self.sequences)
        }


def board_sequences(spec: ScenarioSpec, sequence: str | None) -> list[str]:
    return [sequence] if sequence else [s.slug for s in spec.sequences]


# The board reads two queries of SQLAlchemy Core, no ORM or pydantic object per run: the runs, and one row per
# stored result with the columns the boards read (models.result_scores: protocol, hardware, one per metric).


def _scenario_id(spec: ScenarioSpec):
    scenario = models.Scenario.__table__
    return select(scenario.c.id).where(scenario.c.slug == spec.slug).scalar_subquery()


def _on_boards(run, sub) -> list:
    """The runs a board may show: current, finished, public or anonymous (a private run enters when published)."""
    return [run.c.is_current.is_(True), run.c.status.in_(RANKED), sub.c.visibility.in_(ON_BOARDS)]


def runs_query(spec: ScenarioSpec) -> Select:
    """The scenario's runs a board may show, by id: who ran and the config's labels."""
    run, sub = models.Run.__table__, models.Submission.__table__
    token, user = models.ApiToken.__table__, models.User.__table__
    config = type_coerce(sub.c.config, JSON)
    return (
        select(
            run.c.id,
            run.c.submission_id,
            sub.c.method_name,
            sub.c.kind,
            sub.c.created_at,
            sub.c.visibility,
            user.c.name,
            sub.c.authors,
            sub.c.paper_url,
            sub.c.code_url,
            *(config[path].as_string() for path in LABEL_PATHS),
        )
        .select_from(
            run.join(sub, sub.c.id == run.c.submission_id)
            .join(token, token.c.id == sub.c.token_id)
            .join(user, user.c.id == token.c.user_id)
        )
        .where(sub.c.scenario_id == _scenario_id(spec), *_on_boards(run, sub))
        .order_by(run.c.id)
    )


def results_query(spec: ScenarioSpec, sequence: str | None, columns: Sequence[str]) -> Select:
    """One row per stored result of those runs on the board's sequences: run id, sequence slug, status and the
    sequence_result `columns`, by run id and then in the scenario's sequence order."""
    run, sub = models.Run.__table__, models.Submission.__table__
    result, seq = models.SequenceResult.__table__, models.Sequence.__table__
    return (
        select(result.c.run_id, seq.c.slug, result.c.status, *(result.c[name] for name in columns))
        .select_from(
            result.join(seq, seq.c.id == result.c.sequence_id)
            .join(run, run.c.id == result.c.run_id)
            .join(sub, sub.c.id == run.c.submission_id)
        )
        .where(seq.c.scenario_id == _scenario_id(spec), seq.c.slug.in_(board_sequences(spec, sequence)))
        .where(*_on_boards(run, sub))
        .order_by(result.c.run_id, seq.c.position)
    )


# the config keys the board's labels read (describe_config), each one JSON path into submission.config
LABEL_PATHS = (
    ("field", "type"),
    ("field", "structure"),
    ("field", "feature_dim"),
    ("field", "levels"),
    ("renderer", "type"),
)


@lru_cache(maxsize=4096)
def _labels(field_type: Any, structure: Any, feature_dim: Any, levels: Any, renderer_type: Any) -> dict[str, str]:
    """describe_config of the config keys the labels read (a board has few distinct methods)."""
    if field_type is None and renderer_type is None:
        return {}  # an external result: no config
    field = {k: v for k, v in (("type", field_type), ("structure", structure)) if v is not None}
    if feature_dim is not None and levels is not None:
        field |= {"feature_dim": feature_dim, "levels": levels}
    return describe_config({"field": field, "renderer": {} if renderer_type is None else {"type": renderer_type}})


def build_board(session: Session, spec: ScenarioSpec, sequence: str | None = None) -> Board:
    """The runs of a scenario's board (means over all its sequences) or of one of its sequences, with the
    layout's metrics read: a run is on it when it has a stored result on every board sequence."""
    wanted = board_sequences(spec, sequence)
    keys = [c.metric.key for c in spec.columns]
    results = session.execute(results_query(spec, sequence, ["protocol", "hardware", *keys])).all()
    spans: dict[int, tuple[int, int]] = {}  # run id -> its rows [start, stop), in the board's sequence order
    for i, row in enumerate(results):
        spans[row[0]] = (spans.get(row[0], (i, i))[0], i + 1)

    entries: list[Entry] = []
    starts: list[int] = []  # per entry, its first result row
    for row in session.execute(runs_query(spec)):
        start, stop = spans.get(row[0], (0, 0))
        if stop - start != len(wanted):  # a board sequence not run (not selected, or cancelled): not on it
            continue
        mine = results[start:stop]
        statuses = [r[2] for r in mine]
        ran = [r for r in mine if r[2] == SequenceStatus.SUCCEEDED]
        starts.append(start)
        entries.append(
            Entry(
                index=len(entries),
                run_id=row[0],
                submission_id=row[1],
                method_name=row[2],
                kind=row[3],
                labels=_labels(*row[10:15]),  # shared by the runs of one method: read, never changed
                created_at=row[4],
                sequence_status=dict(zip(wanted, statuses)),
                failed=()
                if len(ran) == len(mine)
                else tuple(slug for slug, status in zip(wanted, statuses) if status != SequenceStatus.SUCCEEDED),
                protocol=protocol_of([r[3] for r in ran]),
                hardware=hardware_of([r[4] for r in ran]),
                visibility=row[5],
                submitter=row[6],
                authors=row[7],
                paper_url=row[8],
                code_url=row[9],
            )
        )
    board = Board(spec, sequence, entries)
    board._values.update(_arrays(results, 5, keys, np.array(starts, dtype=np.int64), len(wanted)))
    return board


def _arrays(
    results: Sequence[Sequence[Any]], first: int, keys: Sequence[str], starts: np.ndarray, sequences: int
) -> dict[str, np.ndarray]:
    """{key: [entries, sequences]} of the values in columns first.. of the result rows; entry e's sequences are
    rows starts[e] .. starts[e] + sequences. NaN where a sequence did not succeed or has no value."""
    values = np.array([r[first:] for r in results], dtype=np.float64).reshape(len(results), len(keys))  # None: NaN
    succeeded = np.array([r[2] == SequenceStatus.SUCCEEDED for r in results], dtype=bool)
    rows = starts[:, None] + np.arange(sequences)[None, :]  # [entries, sequences]
    table = values[rows]  # [entries, sequences, keys]
    table[~succeeded[rows][:, :, None] | ~np.isfinite(table)] = math.nan
    return {key: np.ascontiguousarray(table[:, :, k]) for k, key in enumerate(keys)}


def read_metrics(
    session: Session, spec: ScenarioSpec, sequence: str | None, keys: Sequence[str], entries: Sequence[Entry]
) -> dict[str, np.ndarray]:
    """{key: [runs, sequences]} of more metrics for a built board's entries (NaN unless the sequence
    succeeded)."""
    results = session.execute(results_query(spec, sequence, keys)).all()
    first_row: dict[int, int] = {}
    for i, row in enumerate(results):
        first_row.setdefault(row[0], i)
    starts = np.array([first_row[e.run_id] for e in entries], dtype=np.int64)
    return _arrays(results, 3, keys, starts, len(board_sequences(spec, sequence)))


# ------------------------------------------------------------------------------------------------- ranking


class Cell(NamedTuple):
    value: float | None
    rank: int | None
    mark: Literal["best", "second", "third"] | None


@dataclass(slots=True)  # 10,000 per board: a frozen dataclass sets each field the slow way
class RankedRow:
    entry: Entry
    values: dict[str, float | None]  # the view's columns: the entry's means
    ranks: dict[str, int | None]
    top_mark: int | None

    def cell(self, key: str, column: ranking.RankColumn) -> Cell:
        rank = self.ranks[key]
        return Cell(self.values[key], rank, ranking.marks({key: rank}, [column])[key])  # type: ignore[arg-type]


@dataclass(frozen=True)
class View:
    """A board with its columns chosen and its rows ranked, in the board's order."""

    board: Board
    columns: list[Column]
    rows: list[RankedRow]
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


def group_of(labels: Mapping[str, str], kind: str) -> str:
    """The paper groups board rows by G; external results form their own group."""
    return labels.get("renderer", SubmissionKind.EXTERNAL if kind == SubmissionKind.EXTERNAL else "unknown")


def row_order(entry: Entry) -> tuple:
    """Complete runs by G and submission time, then incomplete ones, fewest failed sequences first."""
    return (len(entry.failed), group_of(entry.labels, entry.kind), entry.created_at, entry.run_id)


def view(board: Board, extra: Sequence[str] = (), hardware: str | None = None) -> View:
    """The board with the layout's columns plus `extra` (catalog keys), over every run or one hardware's, ranked.

    Ranks and marks are among the rows shown (a hardware filter makes a board of that machine); the paper's
    top-5 marks count the layout's columns only, so switching extra columns on moves no superscript. An
    incomplete run's means are None, so it takes no rank, mark or top-5 place."""
    columns = [*board.spec.columns, *(extra_column(k) for k in extra)]
    keys = [c.metric.key for c in columns]
    entries = [e for e in board.entries if hardware is None or e.hardware == hardware]
    shown = np.array([e.index for e in entries], dtype=np.int64)
    rank_cols = rank_columns(columns)
    # column by column, in numpy: each metric's means over the rows shown, then their ranks (0 = unranked)
    column_means = [board.means(k)[shown] for k in keys]
    column_ranks = [ranking.rank_array(m, c.direction, c.precision) for m, c in zip(column_means, rank_cols)]
    layout = [i for i, col in enumerate(columns) if col.group != EXTRA_GROUP]
    tops = ranking.top_marks_array(
        np.array([column_ranks[i] for i in layout], dtype=np.int64).reshape(len(layout), len(entries)).T,
        [rank_cols[i].marked_ranks for i in layout],
    ).tolist()
    mean_lists = [[None if math.isnan(v) else v for v in m.tolist()] for m in column_means]
    rank_lists = [[None if r == 0 else r for r in r_col.tolist()] for r_col in column_ranks]
    values = [dict(zip(keys, row)) for row in zip(*mean_lists)] if keys else [{} for _ in entries]
    table_ranks = [dict(zip(keys, row)) for row in zip(*rank_lists)] if keys else [{} for _ in entries]
    rows = [RankedRow(e, v, r, t or None) for e, v, r, t in zip(entries, values, table_ranks, tops)]
    rows.sort(key=lambda r: row_order(r.entry))
    return View(board, columns, rows, sorted({r.entry.hardware for r in rows}))


def row_out(board_view: View, row: RankedRow) -> LeaderboardRow:
    e = row.entry
    cells = {c.key: row.cell(c.key, c) for c in board_view.rank_columns}
    submitter, method = method_view(e.visibility, e.submitter, e.authors, e.paper_url, e.code_url, sees_all=False)
    # built from the board's own checked values: model_construct skips validating them again, row by row
    return LeaderboardRow.model_construct(
        run_id=e.run_id,
        submission_id=e.submission_id,
        method_name=e.method_name,
        kind=SubmissionKind(e.kind),
        submitter=submitter,
        method=method,
        labels=e.labels,
        top_mark=row.top_mark,
        cells={k: LeaderboardCell.model_construct(value=c.value, rank=c.rank, mark=c.mark) for k, c in cells.items()},
        per_sequence=board_view.board.per_sequence(e, board_view.keys),
        sequence_status={slug: SequenceStatus(status) for slug, status in e.sequence_status.items()},
        complete=e.complete,
        diverged=[slug for slug, status in e.sequence_status.items() if status == SequenceStatus.DIVERGED],
        created_at=e.created_at,
        protocol=e.protocol,
        hardware=e.hardware,
    )


def board_out(board_view: View, offset: int = 0, limit: int | None = None) -> LeaderboardOut:
    """The rows offset .. offset + limit of a view (all of them without a limit) as the API returns them."""
    shown = board_view.rows[offset : None if limit is None else offset + limit]
    return LeaderboardOut(
        scenario=board_view.board.spec.slug,
        sequence=board_view.board.sequence,
        protocol=board_view.board.spec.protocol,
        columns=[column_out(c) for c in board_view.columns],
        rows=[row_out(board_view, r) for r in shown],
        total=len(board_view.rows),
        offset=offset,
        limit=limit,
        hardware=board_view.hardware,
        mixed_hardware=len(board_view.hardware) > 1 or MIXED in board_view.hardware,
    )


def _fmt(value: float | None, precision: int) -> str:
    return "-" if value is None else f"{value:.{precision}f}"


# a spreadsheet runs a cell that starts with one of these as a formula (CSV injection): method names are
# user input, so such a cell gets a leading quote, which spreadsheets show and never evaluate
_FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(value: object) -> str:
    text = str(value)
    return "'" + text if text.startswith(_FORMULA_START) else text


# who made a row's method and where to read about it (an anonymous row names no submitter and no authors)
METHOD_COLUMNS = ("submitter", "authors", "paper_url", "code_url")


def method_cells(row: LeaderboardRow) -> list[str]:
    return [row.submitter or "", row.method.authors, row.method.paper_url or "", row.method.code_url or ""]


def _failed(row: LeaderboardRow) -> list[str]:
    return [slug for slug, status in row.sequence_status.items() if status != SequenceStatus.SUCCEEDED]


def to_csv(board: LeaderboardOut) -> str:
    """One line per row: identity, G/F labels, each metric at its display precision ("fail" for a run with a
    failed or diverged sequence), the top-5 mark, the evaluation protocol and hardware the row's numbers came
    from (the scenario's protocol is the usual one), the sequences that failed or diverged, and who made the
    method (METHOD_COLUMNS)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = [c.key for c in board.columns]
    writer.writerow(
        [
            "run_id",
            "method",
            "kind",
            "renderer",
            "representation",
            *keys,
            "top_mark",
            "protocol",
            "hardware",
            "failed",
            *METHOD_COLUMNS,
        ]
    )
    for row in board.rows:
        values = [
            FAIL
            if not row.complete
            else ""
            if row.cells[c.key].value is None
            else _fmt(row.cells[c.key].value, c.precision)
            for c in board.columns
        ]
        # the numbers are formatted here (never user text); everything else goes through csv_cell
        writer.writerow(
            [
                row.run_id,
                csv_cell(row.method_name),
                csv_cell(row.kind),
                csv_cell(row.labels.get("renderer", "")),
                csv_cell(row.labels.get("representation", "")),
                *values,
                row.top_mark or "",
                csv_cell(row.protocol or ""),
                csv_cell(row.hardware or ""),
                ";".join(_failed(row)),
                *(csv_cell(value) for value in method_cells(row)),
            ]
        )
    return out.getvalue()


_LATEX_SPECIAL = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _latex_cell(cell: LeaderboardCell, precision: int) -> str:
    text = _fmt(cell.value, precision)
    return {
        "best": rf"\textbf{{{text}}}",
        "second": rf"\textcolor{{blue}}{{\textbf{{{text}}}}}",
        "third": rf"\underline{{{text}}}",
    }.get(cell.mark or "", text)


def _latex_header(col: MetricOut) -> str:
    unit = r"$\%$" if col.unit == "%" else latex_escape(col.unit)
    arrow = r"$\downarrow$" if col.direction == "lower" else r"$\uparrow$"
    return f"{latex_escape(col.label)}{{[}}{unit}{{]}}{arrow}"


def to_latex(board: LeaderboardOut) -> str:
    """The board as a tabular in the paper's style (booktabs; needs multirow, graphicx, xcolor); runs with a
    failed or diverged sequence follow in their own blocks, their cells saying fail."""
    groups: list[tuple[str, int]] = []
    for col in board.columns:
        if groups and groups[-1][0] == col.group:
            groups[-1] = (col.group, groups[-1][1] + 1)
        else:
            groups.append((col.group, 1))
    lines = [
        "% \\usepackage{booktabs,multirow,graphicx,xcolor}",
        "\\begin{tabular}{cc" + "c" * len(board.columns) + "}",
        "\\toprule",
        "\\multirow{2}{*}{$\\mathcal{G}$} & \\multirow{2}{*}{$\\mathcal{F}$} & "
        + " & ".join(f"\\multicolumn{{{n}}}{{c}}{{{latex_escape(title)}}}" for title, n in groups)
        + "\\\\",
    ]
    start = 3
    for _, n in groups:
        lines.append(f"\\cmidrule(lr){{{start}-{start + n - 1}}}")
        start += n
    lines.append(" & & " + " & ".join(_latex_header(c) for c in board.columns) + " \\\\")
    by_group: dict[tuple[bool, str], list[LeaderboardRow]] = {}
    for row in board.rows:  # complete rows come first (server.leaderboard.row_order)
        by_group.setdefault((row.complete, group_of(row.labels, row.kind)), []).append(row)
    for (_, group), rows in by_group.items():
        lines.append("\\hline")
        lines.append(f"\\multirow{{{len(rows)}}}{{*}}{{\\rotatebox{{90}}{{{latex_escape(group)}}}}}")
        for row in rows:
            name = latex_escape(row.method_name) + (f"$^{{{row.top_mark}}}$" if row.top_mark else "")
            name += r"$^\dagger$" if _other_protocol(board, row) else ""
            cells = [_latex_cell(row.cells[c.key], c.precision) if row.complete else FAIL for c in board.columns]
            lines.append(f" & {name} & " + " & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", _latex_caption(board), "\\end{tabular}", *_latex_methods(board), ""]
    return "\n".join(lines)


def _latex_methods(board: LeaderboardOut) -> list[str]:
    """After the table, one comment line per row that names its method's submitter, authors and links (they
    would crowd the paper's columns); every such field is one line, so the comment cannot end early."""
    lines = []
    for row in board.rows:
        named = [f"{key}: {value}" for key, value in zip(METHOD_COLUMNS, method_cells(row)) if value]
        if named:
            lines.append(f"% run {row.run_id} ({row.method_name}): " + "; ".join(named))
    return lines


def _other_protocol(board: LeaderboardOut, row: LeaderboardRow) -> bool:
    return row.protocol is not None and row.protocol != board.protocol


def _latex_caption(board: LeaderboardOut) -> str:
    """A note under the table: the evaluation protocol of its numbers, where rows mix their hardware, and
    which sequences the incomplete rows failed."""
    width = 2 + len(board.columns)
    text = f"Evaluation protocol: {latex_escape(board.protocol)}."
    other = sorted({r.protocol for r in board.rows if r.protocol is not None and r.protocol != board.protocol})
    if other:
        text += r" $^\dagger$: protocol " + ", ".join(latex_escape(p) for p in other) + "."
    if board.mixed_hardware and any(c.key in HARDWARE_DEPENDENT for c in board.columns):
        text += " Timings from mixed hardware: " + "; ".join(latex_escape(h) for h in board.hardware) + "."
    failed = [
        f"{latex_escape(r.method_name)} ({latex_escape(', '.join(_failed(r)))})" for r in board.rows if not r.complete
    ]
    if failed:
        text += " fail: a sequence failed or diverged: " + "; ".join(failed) + "."
    return f"\\multicolumn{{{width}}}{{l}}{{\\footnotesize {text}}} \\\\"


# format -> (media type, renderer)
FORMATS: dict[str, tuple[str, Callable[[LeaderboardOut], str]]] = {
    "json": ("application/json", lambda board: board.model_dump_json()),
    "csv": ("text/csv; charset=utf-8", to_csv),
    "latex": ("text/x-tex; charset=utf-8", to_latex),
}

ViewKey = tuple[tuple[str, ...], str | None]  # (extra columns, hardware)
# how many views and bodies a build keeps, and derived things a view keeps (each of those may hold a list
# of every row: a few hundred kB at 10,000 runs)
KEPT = 32
KEPT_DERIVED = 16
_keeping = threading.Lock()


def keep(store: dict, key: Any, make: Callable[[], Any], kept: int = KEPT) -> Any:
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


@dataclass
class _Built:
    """A built board while `board_version` stays the same, with the views and bodies asked of it."""

    version: int
    board: Board
    views: dict[ViewKey, View] = field(default_factory=dict)
    bodies: dict[tuple, str] = field(default_factory=dict)  # (view key, format, offset, limit) -> body


class BoardCache:
    """Built boards, their views and the bodies rendered from them, rebuilt when `board_version` changes (a run
    finished, was rerun, or changed visibility). The views and bodies of one build are
    bounded (KEPT each); a board is built by one request at a time, the others wait for it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, str | None], _Built] = {}
        self._building: dict[tuple[str, str | None], threading.Lock] = {}

    def _built(self, session: Session, spec: ScenarioSpec, sequence: str | None) -> _Built:
        version = board_version(session)
        key = (spec.slug, sequence)
        with self._lock:
            entry = self._entries.get(key)
            building = self._building.setdefault(key, threading.Lock())
        if entry is not None and entry.version == version:
            return entry
        with building:
            with self._lock:
                entry = self._entries.get(key)
            if entry is None or entry.version != version:
                entry = _Built(version, build_board(session, spec, sequence))
                with self._lock:
                    self._entries[key] = entry
        return entry

    def view(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None = None,
        extra: Sequence[str] = (),
        hardware: str | None = None,
    ) -> View:
        built = self._built(session, spec, sequence)
        built.board.load(session, extra)
        return keep(built.views, (tuple(extra), hardware), lambda: view(built.board, extra, hardware))

    def rendered(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None,
        fmt: BoardFormat,
        extra: Sequence[str] = (),
        hardware: str | None = None,
        offset: int = 0,
        limit: int = PAGE_SIZE,
    ) -> str:
        """A view as JSON (rows offset .. offset + limit) or as a CSV / LaTeX export (every row)."""
        built = self._built(session, spec, sequence)
        built.board.load(session, extra)
        views_key = (tuple(extra), hardware)
        page = (offset, limit) if fmt == "json" else (0, None)

        def render() -> str:
            ranked = keep(built.views, views_key, lambda: view(built.board, extra, hardware))
            return FORMATS[fmt][1](board_out(ranked, *page))

        return keep(built.bodies, (views_key, fmt, *page), render)
