"""A paper table as measured here beside the published one: each cell ours / published / difference, the
table's claim checked on both, and the CSV, LaTeX and JSON files of it.

Our cells are means over the row's runs (of the summary key its column names); the published cells are
published.json's. Nothing here computes a metric: the runs did (engine.pipeline).
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from engine.paper.tables import Cells, Column, TableSpec

RowRuns = dict[str, list[tuple[str, dict[str, Any]]]]  # row name -> [(sequence slug, summary)]


@dataclass
class Report:
    spec: TableSpec
    header: list[str]
    ours: Cells
    published: Cells
    runs: RowRuns
    synthetic: bool
    claim_ours: bool | None = None
    claim_published: bool | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def columns(self) -> tuple[Column, ...]:
        return self.spec.columns

    def row_names(self) -> list[str]:
        return [r.name for r in self.spec.rows]


def _finite(value: Any) -> float | None:
    if value is None or isinstance(value, bool):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _mean(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return sum(known) / len(known) if known else None


def our_cells(spec: TableSpec, runs: RowRuns, synthetic: bool) -> Cells:
    """Every cell of ours from the runs: a column's summary key averaged over the row's sequences; in a
    table whose columns are sequences, the row's metric on that sequence (synthetic stand-ins fill only the
    average: they are none of the paper's sequences)."""
    cells: Cells = {}
    for row in spec.rows:
        if row.layer is None:
            continue
        done = runs.get(row.name, [])
        if spec.by_sequence:
            metric = row.metric or ""
            by_slug = {slug: _finite(summary.get(metric)) for slug, summary in done}
            cells[row.name] = {}
            for column in spec.columns:
                if column.source:
                    value = None if synthetic else by_slug.get(column.source)
                else:
                    value = _mean(list(by_slug.values()))
                cells[row.name][column.key] = None if value is None else value * column.scale
        else:
            cells[row.name] = {
                c.key: _scaled(_mean([_finite(summary.get(c.source)) for _, summary in done]), c.scale)
                for c in spec.columns
            }
    if spec.derived is not None and spec.derived_row is not None:
        cells[spec.derived_row] = spec.derived(cells)
    return cells


def _scaled(value: float | None, scale: float) -> float | None:
    return None if value is None else value * scale


def published_cells(spec: TableSpec) -> Cells:
    return {r.row: {k: _finite(v) for k, v in r.values.items()} for r in spec.published.rows}


def build(spec: TableSpec, runs: RowRuns, header: list[str], synthetic: bool) -> Report:
    ours = our_cells(spec, runs, synthetic)
    printed = published_cells(spec)
    # the other systems' rows (NICE-SLAM, Co-SLAM) are printed numbers only: the claims read them from the paper
    mixed = {**ours, **{r.name: printed.get(r.name, {}) for r in spec.rows if r.layer is None}}
    report = Report(spec, header, ours, printed, runs, synthetic)
    report.claim_ours = spec.claim.check(mixed)
    report.claim_published = spec.claim.check(printed)
    if spec.annotate is not None:
        report.notes.extend(spec.annotate(ours, printed))
    return report


def _number(value: float | None, precision: int) -> str:
    return "-" if value is None else f"{value:.{precision}f}"


def cell_text(ours: float | None, published: float | None, precision: int) -> str:
    diff = None if ours is None or published is None else ours - published
    signed = "-" if diff is None else f"{diff:+.{precision}f}"
    return f"{_number(ours, precision)} / {_number(published, precision)} / {signed}"


def _layout(report: Report, names: list[str], columns: tuple[Column, ...]) -> tuple[list[str], list[list[str]]]:
    headers = ["Row", *(c.header for c in columns)]
    body = []
    for name in names:
        mine, theirs = report.ours.get(name, {}), report.published.get(name, {})
        body.append([name, *(cell_text(mine.get(c.key), theirs.get(c.key), c.precision) for c in columns)])
    return headers, body


def blocks(report: Report) -> list[tuple[list[str], list[list[str]]]]:
    """The printed blocks: the table's rows, then (the trade-off) its derived row with its own columns."""
    out = [_layout(report, report.row_names(), report.columns)]
    if report.spec.derived_row is not None:
        out.append(_layout(report, [report.spec.derived_row], report.spec.derived_columns))
    return out


def _plain(headers: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))  # noqa: E731
    return "\n".join([line(headers), "  ".join("-" * w for w in widths), *(line(r) for r in rows)])


def claim_line(report: Report) -> str:
    def word(value: bool | None) -> str:
        return "cannot be checked (a cell is missing)" if value is None else ("holds" if value else "does NOT hold")

    return (
        f"claim: {report.spec.claim.text}\n"
        f"  on these runs: {word(report.claim_ours)}; on the published numbers: {word(report.claim_published)}"
    )


def text(report: Report) -> str:
    parts = [*report.header, "each cell: ours / published / difference (ours - published)", ""]
    for headers, rows in blocks(report):
        parts.extend([_plain(headers, rows), ""])
    parts.append(claim_line(report))
    parts.extend(report.notes)
    return "\n".join(parts)


def csv_text(report: Report) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["table", "row", "column", "ours", "published", "difference", "data"])
    data = "synthetic" if report.synthetic else "real"
    for names, columns in _row_groups(report):
        for name in names:
            for c in columns:
                mine, theirs = report.ours.get(name, {}).get(c.key), report.published.get(name, {}).get(c.key)
                diff = None if mine is None or theirs is None else mine - theirs
                writer.writerow([report.spec.key, name, c.key, _csv(mine), _csv(theirs), _csv(diff), data])
    return buffer.getvalue()


def _csv(value: float | None) -> str:
    return "" if value is None else repr(value)


def _row_groups(report: Report) -> list[tuple[list[str], tuple[Column, ...]]]:
    groups = [(report.row_names(), report.columns)]
    if report.spec.derived_row is not None:
        groups.append(([report.spec.derived_row], report.spec.derived_columns))
    return groups


def tex_escape(text: str) -> str:
    """Text as LaTeX prints it literally."""
    out = []
    for char in text:
        out.append({"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#", "{": r"\{",
                    "}": r"\}", "$": r"\$", "^": r"\^{}", "~": r"\~{}"}.get(char, char))  # fmt: skip
    return "".join(out)


def latex(report: Report) -> str:
    published = report.spec.published
    stand_in = " on synthetic stand-ins" if report.synthetic else ""
    lines = [
        f"% {published.label}: ours / published, {report.header[1] if len(report.header) > 1 else ''}",
        r"\begin{table}[t]",
        r"\centering",
    ]
    for names, columns in _row_groups(report):
        lines.append(r"\begin{tabular}{l" + "c" * len(columns) + "}")
        lines.append(r"\toprule")
        lines.append(" & ".join(["", *(tex_escape(c.header) for c in columns)]) + r" \\")
        lines.append(r"\midrule")
        for name in names:
            mine, theirs = report.ours.get(name, {}), report.published.get(name, {})
            cells = [
                f"{_number(mine.get(c.key), c.precision)} / {_number(theirs.get(c.key), c.precision)}" for c in columns
            ]
            lines.append(" & ".join([tex_escape(name), *cells]) + r" \\")
        lines.append(r"\bottomrule")
        lines.append(r"\end{tabular}")
    lines.append(rf"\caption{{{tex_escape(published.title)}{stand_in}: ours / published.}}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def as_json(report: Report) -> dict[str, Any]:
    rows = []
    for names, columns in _row_groups(report):
        for name in names:
            mine, theirs = report.ours.get(name, {}), report.published.get(name, {})
            rows.append(
                {
                    "row": name,
                    "ours": {c.key: mine.get(c.key) for c in columns},
                    "published": {c.key: theirs.get(c.key) for c in columns},
                    "difference": {
                        c.key: None if mine.get(c.key) is None or theirs.get(c.key) is None
                        else mine[c.key] - theirs[c.key]  # type: ignore[operator]
                        for c in columns
                    },
                    "runs": [{"sequence": slug, "summary": summary} for slug, summary in report.runs.get(name, [])],
                }
            )  # fmt: skip
    return {
        "table": report.spec.key,
        "label": report.spec.published.label,
        "title": report.spec.published.title,
        "header": report.header,
        "data": "synthetic" if report.synthetic else "real",
        "rows": rows,
        "claim": {"text": report.spec.claim.text, "ours": report.claim_ours, "published": report.claim_published},
        "notes": report.notes,
    }


def write(report: Report, out: Path) -> dict[str, Path]:
    """table.csv, table.tex and table.json (named by the table) in out; their paths."""
    out.mkdir(parents=True, exist_ok=True)
    stem = report.spec.command
    files = {"csv": out / f"{stem}.csv", "latex": out / f"{stem}.tex", "json": out / f"{stem}.json"}
    files["csv"].write_text(csv_text(report))
    files["latex"].write_text(latex(report))
    files["json"].write_text(json.dumps(as_json(report), indent=1))
    return files


__all__ = ["Report", "RowRuns", "build", "cell_text", "our_cells", "published_cells", "text", "write"]
