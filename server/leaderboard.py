"""Leaderboards: current runs that finished every sequence, ranked by server.ranking, rendered as JSON/CSV/LaTeX."""
from __future__ import annotations

import csv
import io
from collections.abc import Mapping

from sqlalchemy import func, select
from sqlalchemy.orm import Session, selectinload

from server import models, ranking
from server.scenarios import Column, ScenarioSpec
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut

FINISHED_SEQUENCE = ("succeeded", "diverged")  # a diverged sequence still reports what it reached
BOARD_RUN_STATUSES = ("succeeded", "partial")


def column_out(col: Column) -> MetricOut:
    m = col.metric
    return MetricOut(key=m.key, label=m.label, unit=m.unit, direction=m.direction, precision=m.precision,
                     group=col.group, marked_ranks=col.marked_ranks)


def describe_config(config: Mapping | None) -> dict[str, str]:
    """G, F and structure of an engine config, labelled as in the paper's tables (empty for external results)."""
    from engine.presets import FIELD_LABELS, LEADERBOARD_RENDERERS

    if not config:
        return {}
    field, renderer = config.get("field", {}), config.get("renderer", {})
    g_labels = {g["type"]: label for label, g in LEADERBOARD_RENDERERS}
    labels = {"renderer": g_labels.get(renderer.get("type"), str(renderer.get("type"))),
              "representation": FIELD_LABELS.get(field.get("type"), str(field.get("type")))}
    if "structure" in field:
        labels["structure"] = str(field["structure"])
    if "feature_dim" in field and "levels" in field:
        labels["dims"] = f"{field['feature_dim']}x{field['levels']}"
    return labels


def board_version(session: Session, scenario_slug: str) -> tuple:
    """A cheap fingerprint of everything a board of this scenario depends on (cache key)."""
    q = (
        select(func.count(models.Run.id), func.max(models.Run.finished_at), func.sum(models.Run.id))
        .join(models.Submission)
        .join(models.Scenario)
        .where(models.Scenario.slug == scenario_slug, models.Run.is_current.is_(True),
               models.Run.status.in_(BOARD_RUN_STATUSES))
    )
    return tuple(session.execute(q).one())


def build_board(session: Session, spec: ScenarioSpec, sequence_slug: str | None = None) -> LeaderboardOut:
    """The board of a scenario (means over all its sequences) or of one of its sequences."""
    runs = session.scalars(
        select(models.Run)
        .join(models.Submission)
        .join(models.Scenario)
        .where(models.Scenario.slug == spec.slug, models.Run.is_current.is_(True),
               models.Run.status.in_(BOARD_RUN_STATUSES))
        .options(selectinload(models.Run.submission),
                 selectinload(models.Run.results).selectinload(models.SequenceResult.sequence))
        .order_by(models.Run.id)
    ).all()
    wanted = [sequence_slug] if sequence_slug else [s.slug for s in spec.sequences]
    keys = [c.metric.key for c in spec.columns]
    candidates = []
    for run in runs:
        by_seq = {r.sequence.slug: r for r in run.results if r.status in FINISHED_SEQUENCE}
        if all(slug in by_seq for slug in wanted):
            per_sequence = {slug: {k: by_seq[slug].metrics.get(k) for k in keys} for slug in wanted}
            diverged = [slug for slug in wanted if by_seq[slug].status == "diverged"]
            candidates.append((run, per_sequence, diverged))
    values = [ranking.mean_over_sequences(list(per.values()), keys) for _, per, _ in candidates]
    rank_cols = [ranking.RankColumn(c.metric.key, c.metric.direction, c.metric.precision, c.marked_ranks)
                 for c in spec.columns]
    table_ranks = ranking.rank_table(values, rank_cols)
    tops = ranking.top_marks(table_ranks, rank_cols)
    rows = []
    for (run, per_sequence, diverged), vals, ranks, top in zip(candidates, values, table_ranks, tops):
        cell_marks = ranking.marks(ranks, rank_cols)
        rows.append(LeaderboardRow(
            run_id=run.id, submission_id=run.submission_id, method_name=run.submission.method_name,
            kind=run.submission.kind, labels=describe_config(run.submission.config), top_mark=top,
            cells={k: LeaderboardCell(value=vals[k], rank=ranks[k], mark=cell_marks[k]) for k in keys},
            per_sequence=per_sequence, diverged=diverged, created_at=run.submission.created_at,
        ))
    rows.sort(key=lambda r: (group_of(r), r.created_at, r.run_id))
    return LeaderboardOut(scenario=spec.slug, sequence=sequence_slug, columns=[column_out(c) for c in spec.columns],
                          rows=rows)


def group_of(row: LeaderboardRow) -> str:
    """The paper groups board rows by G; external results form their own group."""
    return row.labels.get("renderer", "external" if row.kind == "external" else "unknown")


def _fmt(value: float | None, precision: int) -> str:
    return "-" if value is None else f"{value:.{precision}f}"


def to_csv(board: LeaderboardOut) -> str:
    """One line per row: identity, G/F labels, each metric at its display precision, the top-5 mark."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = [c.key for c in board.columns]
    writer.writerow(["run_id", "method", "kind", "renderer", "representation", *keys, "top_mark"])
    for row in board.rows:
        values = ["" if row.cells[c.key].value is None else _fmt(row.cells[c.key].value, c.precision)
                  for c in board.columns]
        writer.writerow([row.run_id, row.method_name, row.kind, row.labels.get("renderer", ""),
                         row.labels.get("representation", ""), *values, row.top_mark or ""])
    return out.getvalue()


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                  "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}"}


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(ch, ch) for ch in text)


def _latex_cell(cell: LeaderboardCell, precision: int) -> str:
    text = _fmt(cell.value, precision)
    return {"best": rf"\textbf{{{text}}}", "second": rf"\textcolor{{blue}}{{\textbf{{{text}}}}}",
            "third": rf"\underline{{{text}}}"}.get(cell.mark or "", text)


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
        + " & ".join(f"\\multicolumn{{{n}}}{{c}}{{{latex_escape(title)}}}" for title, n in groups) + "\\\\",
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
