"""Leaderboards: current runs that finished every sequence, ranked by server.ranking, rendered as JSON/CSV/LaTeX.

A board is built once per scenario (or sequence) with every metric of the catalog averaged (`build_board`);
`view` picks its columns (the layout's, plus extra ones a user switches on) and its rows (all, or one
hardware's) and ranks them. `BoardCache` is the one cache of built boards and of the default view's
renderings; the API and the pages both read through it.
"""

from __future__ import annotations

import csv
import io
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import ColumnElement, case, func, select
from sqlalchemy.orm import Session, selectinload

from engine.labels import describe
from engine.metrics.catalog import METRICS
from engine.provenance import Provenance
from engine.results import SequenceStatus
from server import models, ranking
from server.lifecycle import ON_BOARDS, RANKED, WITH_NUMBERS, Visibility
from server.errors import BadRequest
from server.scenarios import Column, Metric, ScenarioSpec
from server.runs import method_info
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut, SubmissionKind

BoardFormat = Literal["json", "csv", "latex"]
EXTRA_GROUP = "Extra"  # the group of the columns a user switches on; the paper's top-5 marks ignore it
# the catalog's columns whose value depends on the machine that ran (a board mixing hardware says so)
HARDWARE_DEPENDENT = frozenset({"tracking_ms", "mapping_ms", "total_s", "peak_memory_mb"})
MIXED = "mixed"  # a run whose sequences disagree (on hardware or protocol)
UNRECORDED = "unrecorded"  # results stored before provenance / protocols were recorded
# what `extra=trajectory` stands for: the RPE and ATE rotation columns (docs/protocol.md, RPE)
EXTRA_SETS = {"trajectory": ("rpe_trans_cm", "rpe_rot_deg", "ate_rot_deg")}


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


def hardware_of(summaries: Sequence[Provenance | None]) -> str:
    """A run's hardware: its sequences' (Provenance.hardware) if they agree, else "mixed"."""
    labels = {UNRECORDED if p is None else p.hardware() for p in summaries}
    return labels.pop() if len(labels) == 1 else MIXED


def protocol_of(protocols: Sequence[str | None]) -> str:
    """A run's evaluation protocol: its sequences' if they agree, else "mixed"."""
    found = {UNRECORDED if p is None else p for p in protocols}
    return found.pop() if len(found) == 1 else MIXED


def describe_config(config: Mapping[str, Any] | None) -> dict[str, str]:
    """G, F and structure of an engine config in the paper's words (engine.labels), plus the grid's dims;
    empty for external results, which have no config."""
    if not config:
        return {}
    labels = describe(dict(config))
    out = {"renderer": labels.renderer, "representation": labels.field, "structure": labels.structure}
    field = config.get("field", {})
    if "feature_dim" in field and "levels" in field:
        out["dims"] = f"{field['feature_dim']}x{field['levels']}"
    return out


@dataclass(frozen=True)
class Score:
    """A run's numbers on a set of sequences: the mean of each metric, and what each sequence gave."""

    means: dict[str, float | None]
    per_sequence: dict[str, dict[str, float | None]]
    diverged: list[str]  # sequences that diverged: their numbers count, and are marked


def score(results: Mapping[str, models.SequenceResult], wanted: Sequence[str], keys: Sequence[str]) -> Score | None:
    """The run's score over `wanted`, or None unless every one of them has numbers (succeeded or diverged)."""
    finished = {slug: r for slug, r in results.items() if r.status in WITH_NUMBERS}
    if not all(slug in finished for slug in wanted):
        return None
    per_sequence = {slug: {k: getattr(finished[slug].metrics, k) for k in keys} for slug in wanted}
    diverged = [slug for slug in wanted if finished[slug].status == SequenceStatus.DIVERGED]
    return Score(ranking.mean_over_sequences(list(per_sequence.values()), keys), per_sequence, diverged)


def on_board(scenario_slug: str) -> tuple[ColumnElement[bool], ...]:
    """Which runs (joined to their submission and scenario) a board holds: the current finished runs of the
    scenario whose submission is public or anonymous (a private one enters when published)."""
    return (
        models.Scenario.slug == scenario_slug,
        models.Run.is_current.is_(True),
        models.Run.status.in_(RANKED),
        models.Submission.visibility.in_(ON_BOARDS),
    )


def board_version(session: Session, scenario_slug: str) -> tuple:
    """A cheap fingerprint of everything a board of this scenario depends on (cache key). Publishing only
    makes runs more public, so the count of runs and of anonymous ones changes with every publish."""
    anonymous = func.count(case((models.Submission.visibility == Visibility.ANONYMOUS, 1)))
    q = (
        select(func.count(models.Run.id), func.max(models.Run.finished_at), func.sum(models.Run.id), anonymous)
        .join(models.Submission)
        .join(models.Scenario)
        .where(*on_board(scenario_slug))
    )
    return tuple(session.execute(q).one())


@dataclass(frozen=True)
class Entry:
    """A ranked run of a built board: who it is and its numbers on every catalog metric."""

    row: LeaderboardRow  # cells empty: `view` ranks them
    score: Score
    protocol: str
    hardware: str


@dataclass(frozen=True)
class Board:
    spec: ScenarioSpec
    sequence: str | None
    entries: list[Entry]


def build_board(session: Session, spec: ScenarioSpec, sequence_slug: str | None = None) -> Board:
    """The runs of a scenario's board (means over all its sequences) or of one of its sequences."""
    runs = session.scalars(
        select(models.Run)
        .join(models.Submission)
        .join(models.Scenario)
        .where(*on_board(spec.slug))
        .options(
            selectinload(models.Run.submission).selectinload(models.Submission.token),
            selectinload(models.Run.results).selectinload(models.SequenceResult.sequence),
        )
        .order_by(models.Run.id)
    ).all()
    wanted = [sequence_slug] if sequence_slug else [s.slug for s in spec.sequences]
    keys = list(METRICS)
    entries = []
    for run in runs:
        results = {r.sequence.slug: r for r in run.results}
        found = score(results, wanted, keys)
        if found is None:
            continue
        summaries = [results[slug].metrics for slug in wanted]
        submitter, method = method_info(run.submission)  # as a visitor sees it: anonymous rows name nobody
        row = LeaderboardRow(
            run_id=run.id,
            submission_id=run.submission_id,
            method_name=run.submission.method_name,
            kind=run.submission.kind,
            submitter=submitter,
            method=method,
            labels=describe_config(run.submission.config),
            top_mark=None,
            cells={},
            per_sequence={},
            diverged=found.diverged,
            created_at=run.submission.created_at,
        )
        entries.append(
            Entry(
                row, found, protocol_of([m.protocol for m in summaries]), hardware_of([m.provenance for m in summaries])
            )
        )
    return Board(spec, sequence_slug, entries)


def view(board: Board, extra: Sequence[str] = (), hardware: str | None = None) -> LeaderboardOut:
    """The board with the layout's columns plus `extra` (catalog keys), over every run or one hardware's, ranked.

    Ranks and marks are among the rows shown (a hardware filter makes a board of that machine); the paper's
    top-5 marks count the layout's columns only, so switching extra columns on moves no superscript."""
    spec = board.spec
    columns = [*spec.columns, *(extra_column(k) for k in extra)]
    keys = [c.metric.key for c in columns]
    entries = [e for e in board.entries if hardware is None or e.hardware == hardware]
    values = [{k: e.score.means[k] for k in keys} for e in entries]
    rank_cols = [
        ranking.RankColumn(c.metric.key, c.metric.direction, c.metric.precision, c.marked_ranks) for c in columns
    ]
    table_ranks = ranking.rank_table(values, rank_cols)
    tops = ranking.top_marks(table_ranks, [c for c, col in zip(rank_cols, columns) if col.group != EXTRA_GROUP])
    rows = []
    for entry, vals, ranks, top in zip(entries, values, table_ranks, tops):
        cell_marks = ranking.marks(ranks, rank_cols)
        rows.append(
            entry.row.model_copy(
                update={
                    "top_mark": top,
                    "cells": {k: LeaderboardCell(value=vals[k], rank=ranks[k], mark=cell_marks[k]) for k in keys},
                    "per_sequence": {slug: {k: seq[k] for k in keys} for slug, seq in entry.score.per_sequence.items()},
                    "protocol": entry.protocol,
                    "hardware": entry.hardware,
                }
            )
        )
    rows.sort(key=lambda r: (group_of(r), r.created_at, r.run_id))
    present = sorted({r.hardware for r in rows if r.hardware is not None})
    return LeaderboardOut(
        scenario=spec.slug,
        sequence=board.sequence,
        protocol=spec.protocol,
        columns=[column_out(c) for c in columns],
        rows=rows,
        hardware=present,
        mixed_hardware=len(present) > 1 or MIXED in present,
    )


def group_of(row: LeaderboardRow) -> str:
    """The paper groups board rows by G; external results form their own group."""
    return row.labels.get("renderer", SubmissionKind.EXTERNAL if row.kind == SubmissionKind.EXTERNAL else "unknown")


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


def to_csv(board: LeaderboardOut) -> str:
    """One line per row: identity, G/F labels, each metric at its display precision, the top-5 mark, and the
    evaluation protocol and hardware the row's numbers came from (the scenario's protocol is the usual one)."""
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
            *METHOD_COLUMNS,
        ]
    )
    for row in board.rows:
        values = [
            "" if row.cells[c.key].value is None else _fmt(row.cells[c.key].value, c.precision) for c in board.columns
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
    """The board as a tabular in the paper's style (booktabs; needs multirow, graphicx, xcolor)."""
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
    by_group: dict[str, list[LeaderboardRow]] = {}
    for row in board.rows:
        by_group.setdefault(group_of(row), []).append(row)
    for group, rows in by_group.items():
        lines.append("\\hline")
        lines.append(f"\\multirow{{{len(rows)}}}{{*}}{{\\rotatebox{{90}}{{{latex_escape(group)}}}}}")
        for row in rows:
            name = latex_escape(row.method_name) + (f"$^{{{row.top_mark}}}$" if row.top_mark else "")
            name += r"$^\dagger$" if _other_protocol(board, row) else ""
            cells = [_latex_cell(row.cells[c.key], c.precision) for c in board.columns]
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
    """A note under the table: the evaluation protocol of its numbers and, where rows mix, their hardware."""
    width = 2 + len(board.columns)
    text = f"Evaluation protocol: {latex_escape(board.protocol)}."
    other = sorted({r.protocol for r in board.rows if r.protocol is not None and r.protocol != board.protocol})
    if other:
        text += r" $^\dagger$: protocol " + ", ".join(latex_escape(p) for p in other) + "."
    if board.mixed_hardware and any(c.key in HARDWARE_DEPENDENT for c in board.columns):
        text += " Timings from mixed hardware: " + "; ".join(latex_escape(h) for h in board.hardware) + "."
    return f"\\multicolumn{{{width}}}{{l}}{{\\footnotesize {text}}} \\\\"


# format -> (media type, renderer)
FORMATS: dict[str, tuple[str, Callable[[LeaderboardOut], str]]] = {
    "json": ("application/json", lambda board: board.model_dump_json()),
    "csv": ("text/csv; charset=utf-8", to_csv),
    "latex": ("text/x-tex; charset=utf-8", to_latex),
}


class BoardCache:
    """Built boards, and the default view and its renderings, rebuilt when `board_version` of their scenario
    changes. Other views (extra columns, a hardware) are ranked from the built board on each request."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # (scenario, sequence) -> (version, built board, default view, {format: body of the default view})
        self._entries: dict[tuple[str, str | None], tuple[tuple, Board, LeaderboardOut, dict[str, str]]] = {}

    def _entry(self, session: Session, spec: ScenarioSpec, sequence: str | None):
        version = board_version(session, spec.slug)
        key = (spec.slug, sequence)
        with self._lock:
            entry = self._entries.get(key)
        if entry is None or entry[0] != version:
            built = build_board(session, spec, sequence)
            entry = (version, built, view(built), {})
            with self._lock:
                self._entries[key] = entry
        return entry

    def board(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None = None,
        extra: Sequence[str] = (),
        hardware: str | None = None,
    ) -> LeaderboardOut:
        _, built, default, _ = self._entry(session, spec, sequence)
        return default if not extra and hardware is None else view(built, extra, hardware)

    def rendered(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None,
        fmt: BoardFormat,
        extra: Sequence[str] = (),
        hardware: str | None = None,
    ) -> str:
        _, built, default, bodies = self._entry(session, spec, sequence)
        if extra or hardware is not None:
            return FORMATS[fmt][1](view(built, extra, hardware))
        if fmt not in bodies:
            bodies[fmt] = FORMATS[fmt][1](default)
        return bodies[fmt]
