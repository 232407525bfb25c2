"""Leaderboards: current runs that finished every sequence, ranked by server.ranking, rendered as JSON/CSV/LaTeX.

`BoardCache` is the one cache of built and rendered boards; the API and the pages both read through it.
"""

from __future__ import annotations

import csv
import io
import threading
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from engine.labels import describe
from engine.results import SequenceStatus
from server import models, ranking
from server.lifecycle import RANKED, WITH_NUMBERS
from server.scenarios import Column, ScenarioSpec
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut, SubmissionKind

BoardFormat = Literal["json", "csv", "latex"]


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


def board_version(session: Session, scenario_slug: str) -> tuple:
    """A cheap fingerprint of everything a board of this scenario depends on (cache key)."""
    q = (
        select(func.count(models.Run.id), func.max(models.Run.finished_at), func.sum(models.Run.id))
        .join(models.Submission)
        .join(models.Scenario)
        .where(models.Scenario.slug == scenario_slug, models.Run.is_current.is_(True), models.Run.status.in_(RANKED))
    )
    return tuple(session.execute(q).one())


def build_board(session: Session, spec: ScenarioSpec, sequence_slug: str | None = None) -> LeaderboardOut:
    """The board of a scenario (means over all its sequences) or of one of its sequences."""
    runs = session.scalars(
        select(models.Run)
        .join(models.Submission)
        .join(models.Scenario)
        .where(models.Scenario.slug == spec.slug, models.Run.is_current.is_(True), models.Run.status.in_(RANKED))
        .options(
            selectinload(models.Run.submission),
            selectinload(models.Run.results).selectinload(models.SequenceResult.sequence),
        )
        .order_by(models.Run.id)
    ).all()
    wanted = [sequence_slug] if sequence_slug else [s.slug for s in spec.sequences]
    keys = [c.metric.key for c in spec.columns]
    candidates = []
    for run in runs:
        found = score({r.sequence.slug: r for r in run.results}, wanted, keys)
        if found is not None:
            candidates.append((run, found))
    values = [found.means for _, found in candidates]
    rank_cols = [
        ranking.RankColumn(c.metric.key, c.metric.direction, c.metric.precision, c.marked_ranks) for c in spec.columns
    ]
    table_ranks = ranking.rank_table(values, rank_cols)
    tops = ranking.top_marks(table_ranks, rank_cols)
    rows = []
    for (run, found), vals, ranks, top in zip(candidates, values, table_ranks, tops):
        cell_marks = ranking.marks(ranks, rank_cols)
        rows.append(
            LeaderboardRow(
                run_id=run.id,
                submission_id=run.submission_id,
                method_name=run.submission.method_name,
                kind=run.submission.kind,
                labels=describe_config(run.submission.config),
                top_mark=top,
                cells={k: LeaderboardCell(value=vals[k], rank=ranks[k], mark=cell_marks[k]) for k in keys},
                per_sequence=found.per_sequence,
                diverged=found.diverged,
                created_at=run.submission.created_at,
            )
        )
    rows.sort(key=lambda r: (group_of(r), r.created_at, r.run_id))
    return LeaderboardOut(
        scenario=spec.slug, sequence=sequence_slug, columns=[column_out(c) for c in spec.columns], rows=rows
    )


def group_of(row: LeaderboardRow) -> str:
    """The paper groups board rows by G; external results form their own group."""
    return row.labels.get("renderer", SubmissionKind.EXTERNAL if row.kind == SubmissionKind.EXTERNAL else "unknown")


def _fmt(value: float | None, precision: int) -> str:
    return "-" if value is None else f"{value:.{precision}f}"


def to_csv(board: LeaderboardOut) -> str:
    """One line per row: identity, G/F labels, each metric at its display precision, the top-5 mark."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = [c.key for c in board.columns]
    writer.writerow(["run_id", "method", "kind", "renderer", "representation", *keys, "top_mark"])
    for row in board.rows:
        values = [
            "" if row.cells[c.key].value is None else _fmt(row.cells[c.key].value, c.precision) for c in board.columns
        ]
        writer.writerow(
            [
                row.run_id,
                row.method_name,
                row.kind,
                row.labels.get("renderer", ""),
                row.labels.get("representation", ""),
                *values,
                row.top_mark or "",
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
            cells = [_latex_cell(row.cells[c.key], c.precision) for c in board.columns]
            lines.append(f" & {name} & " + " & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", ""]
    return "\n".join(lines)


# format -> (media type, renderer)
FORMATS: dict[str, tuple[str, Callable[[LeaderboardOut], str]]] = {
    "json": ("application/json", lambda board: board.model_dump_json()),
    "csv": ("text/csv; charset=utf-8", to_csv),
    "latex": ("text/x-tex; charset=utf-8", to_latex),
}


class BoardCache:
    """Built boards and their renderings, rebuilt when `board_version` of their scenario changes."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # (scenario, sequence) -> (version, board, {format: body})
        self._entries: dict[tuple[str, str | None], tuple[tuple, LeaderboardOut, dict[str, str]]] = {}

    def _entry(self, session: Session, spec: ScenarioSpec, sequence: str | None):
        version = board_version(session, spec.slug)
        key = (spec.slug, sequence)
        with self._lock:
            entry = self._entries.get(key)
        if entry is None or entry[0] != version:
            entry = (version, build_board(session, spec, sequence), {})
            with self._lock:
                self._entries[key] = entry
        return entry

    def board(self, session: Session, spec: ScenarioSpec, sequence: str | None = None) -> LeaderboardOut:
        return self._entry(session, spec, sequence)[1]

    def rendered(self, session: Session, spec: ScenarioSpec, sequence: str | None, fmt: BoardFormat) -> str:
        _, board, bodies = self._entry(session, spec, sequence)
        if fmt not in bodies:
            bodies[fmt] = FORMATS[fmt][1](board)
        return bodies[fmt]
