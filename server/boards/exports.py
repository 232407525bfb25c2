"""A board as CSV or LaTeX, from the API's LeaderboardOut: the ranked rows, then the unofficial ones (where the
export asked for them), then the paper's printed rows, each block saying what it is."""

from __future__ import annotations

import csv
import io
from collections.abc import Callable, Iterable

from server.boards.view import HARDWARE_DEPENDENT
from server.schemas import LeaderboardCell, LeaderboardOut, LeaderboardRow, MetricOut, PublishedRowOut

FAIL = "fail"  # what an export's cell says where a sequence failed or diverged
EXTERNAL = "external"  # the G and F of an external result (it has no engine config)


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


def failed(row: LeaderboardRow) -> list[str]:
    return [slug for slug, status in row.sequence_status.items() if status != "succeeded"]


def g_and_f(row: LeaderboardRow | PublishedRowOut) -> tuple[str, str]:
    """The row's G and F labels; an external result or another system's row names what it is instead."""
    if row.labels is not None:
        return row.labels.renderer, row.labels.representation
    if isinstance(row, PublishedRowOut):
        return row.method or "", row.method or ""
    return EXTERNAL, EXTERNAL


def measured_rows(board: LeaderboardOut) -> list[LeaderboardRow]:
    return [*board.rows, *board.unofficial]


CSV_HEAD = ("source", "run_id", "run_ids", "n", "method", "kind", "renderer", "representation", "structure", "dims")
CSV_TAIL = (
    "top_mark",
    "track",
    "official",
    "unofficial_reasons",
    "published_row",
    "protocol",
    "hardware",
    "plugins",
    "failed",
)


def to_csv(board: LeaderboardOut) -> str:
    """One line per row: identity, G/F labels, each metric at its display precision ("fail" for a run with a
    failed or diverged sequence) and its spread over the row's runs (`_sd`), the top-5 mark, the track, whether
    it is ranked and why not, the evaluation protocol, hardware and plugin versions its numbers came from, the
    sequences that failed or diverged, and who made the method (METHOD_COLUMNS); the paper's rows follow (source
    `paper`)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    keys = [c.key for c in board.columns]
    writer.writerow([*CSV_HEAD, *keys, *(f"{k}_sd" for k in keys), *CSV_TAIL, *METHOD_COLUMNS])
    for row in measured_rows(board):
        g, f = g_and_f(row)
        values = [
            FAIL
            if not row.complete
            else ""
            if row.cells[c.key].value is None
            else _fmt(row.cells[c.key].value, c.precision)
            for c in board.columns
        ]
        spreads = [
            "" if row.cells[c.key].spread is None else _fmt(row.cells[c.key].spread, c.precision) for c in board.columns
        ]
        # the numbers are formatted here (never user text); everything else goes through csv_cell
        writer.writerow(
            [
                row.source,
                row.run_id,
                ";".join(map(str, row.run_ids)),
                row.n,
                csv_cell(row.method_name),
                csv_cell(row.kind),
                csv_cell(g),
                csv_cell(f),
                # the engine's own words (engine.labels), never user text: a lone "-" stays as it is
                row.labels.structure if row.labels else "-",
                row.labels.dims if row.labels else "-",
                *values,
                *spreads,
                row.top_mark or "",
                csv_cell(row.track),
                "yes" if row.official else "no",
                csv_cell("; ".join(row.unofficial_reasons)),
                csv_cell(row.published_row or ""),
                csv_cell(row.protocol or ""),
                csv_cell(row.hardware or ""),
                csv_cell("; ".join(f"{key} {version}" for key, version in sorted(row.plugins.items()))),
                ";".join(failed(row)),
                *(csv_cell(value) for value in method_cells(row)),
            ]
        )
    for printed in board.published:
        g, f = g_and_f(printed)
        cells = [printed.cells.get(c.key) for c in board.columns]
        writer.writerow(
            [
                printed.source,
                "",
                "",
                "",
                csv_cell(f"{printed.table}: {printed.row}"),
                "paper",
                csv_cell(g),
                csv_cell(f),
                printed.labels.structure if printed.labels else "-",
                printed.labels.dims if printed.labels else "-",
                *(
                    "" if cell is None or cell.value is None else _fmt(cell.value, c.precision)
                    for cell, c in zip(cells, board.columns)
                ),
                *("" for _ in keys),
                printed.top_mark or "",
                "paper",
                *("" for _ in CSV_TAIL[2:]),
                *("" for _ in METHOD_COLUMNS),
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


def _marked(text: str, mark: str | None) -> str:
    return {
        "best": rf"\textbf{{{text}}}",
        "second": rf"\textcolor{{blue}}{{\textbf{{{text}}}}}",
        "third": rf"\underline{{{text}}}",
    }.get(mark or "", text)


def _latex_cell(cell: LeaderboardCell, precision: int) -> str:
    text = _fmt(cell.value, precision)
    if cell.spread is not None:
        text += rf"{{\scriptsize$\pm${_fmt(cell.spread, precision)}}}"
    return _marked(text, cell.mark)


def _latex_header(col: MetricOut) -> str:
    unit = r"$\%$" if col.unit == "%" else latex_escape(col.unit)
    arrow = r"$\downarrow$" if col.direction == "lower" else r"$\uparrow$"
    return f"{latex_escape(col.label)}{{[}}{unit}{{]}}{arrow}"


def _blocks(rows: Iterable[LeaderboardRow], key: Callable[[LeaderboardRow], str]) -> dict[str, list[LeaderboardRow]]:
    """Consecutive rows grouped by `key`, in their order (the rows come in the board's one order)."""
    out: dict[str, list[LeaderboardRow]] = {}
    for row in rows:
        out.setdefault(key(row), []).append(row)
    return out


def to_latex(board: LeaderboardOut) -> str:
    """The board as a tabular in the paper's style (booktabs; needs multirow, graphicx, xcolor): ranked rows by
    G, rows with a failed or diverged sequence and unofficial rows in their own blocks, the paper's printed rows
    last."""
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

    def add_block(title: str, rows: list[LeaderboardRow]) -> None:
        lines.append("\\hline")
        lines.append(f"\\multirow{{{len(rows)}}}{{*}}{{\\rotatebox{{90}}{{{latex_escape(title)}}}}}")
        for row in rows:
            name = latex_escape(row.method_name) + (f"$^{{{row.top_mark}}}$" if row.top_mark else "")
            name += r"$^\dagger$" if _other_protocol(board, row) else ""
            name += f" ($n={row.n}$)" if row.n > 1 else ""
            cells = [_latex_cell(row.cells[c.key], c.precision) if row.complete else FAIL for c in board.columns]
            lines.append(f" & {name} & " + " & ".join(cells) + " \\\\")

    complete = [r for r in board.rows if r.complete]
    for g, rows in _blocks(complete, lambda r: g_and_f(r)[0]).items():
        add_block(g, rows)
    incomplete = [r for r in board.rows if not r.complete]
    if incomplete:
        add_block(FAIL, incomplete)
    if board.unofficial:
        add_block("unofficial", board.unofficial)
    if board.published:
        lines.append("\\hline")
        lines.append(f"\\multirow{{{len(board.published)}}}{{*}}{{\\rotatebox{{90}}{{paper}}}}")
        for printed in board.published:
            g, f = g_and_f(printed)
            name = latex_escape(printed.method or f"{g} / {f}") + (
                f"$^{{{printed.top_mark}}}$" if printed.top_mark else ""
            )
            cells = []
            for c in board.columns:
                cell = printed.cells.get(c.key)
                cells.append("-" if cell is None else _marked(_fmt(cell.value, c.precision), cell.mark))
            lines.append(f" & {name} & " + " & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", _latex_caption(board), "\\end{tabular}", *_latex_methods(board), ""]
    return "\n".join(lines)


def _latex_methods(board: LeaderboardOut) -> list[str]:
    """After the table, one comment line per row that names its method's submitter, authors and links (they
    would crowd the paper's columns) and why an unofficial row is not ranked; every such field is one line, so
    the comment cannot end early."""
    lines = []
    for row in measured_rows(board):
        named = [f"{key}: {value}" for key, value in zip(METHOD_COLUMNS, method_cells(row)) if value]
        if row.unofficial_reasons:
            named.append("unofficial: " + "; ".join(row.unofficial_reasons))
        if row.n > 1:
            named.append("runs: " + ", ".join(map(str, row.run_ids)))
        if named:
            text = "; ".join(named).replace("\n", " ").replace("\r", " ")
            lines.append(f"% run {row.run_id} ({row.method_name}): " + text)
    return lines


def _other_protocol(board: LeaderboardOut, row: LeaderboardRow) -> bool:
    return row.protocol is not None and row.protocol != board.protocol


def _latex_caption(board: LeaderboardOut) -> str:
    """A note under the table: the track and evaluation protocol of its numbers, where rows mix their hardware,
    which sequences the incomplete rows failed, and what the paper's rows are."""
    width = 2 + len(board.columns)
    text = f"Track: {latex_escape(board.track)}. Evaluation protocol: {latex_escape(board.protocol)}."
    rows = measured_rows(board)
    other = sorted({r.protocol for r in rows if r.protocol is not None and r.protocol != board.protocol})
    if other:
        text += r" $^\dagger$: protocol " + ", ".join(latex_escape(p) for p in other) + "."
    if any(r.n > 1 for r in rows):
        text += r" $\pm$: sample standard deviation over the row's $n$ runs."
    if board.mixed_hardware and any(c.key in HARDWARE_DEPENDENT for c in board.columns):
        text += " Timings from mixed hardware: " + "; ".join(latex_escape(h) for h in board.hardware) + "."
    failures = [f"{latex_escape(r.method_name)} ({latex_escape(', '.join(failed(r)))})" for r in rows if not r.complete]
    if failures:
        text += " fail: a sequence failed or diverged: " + "; ".join(failures) + "."
    if board.unofficial:
        text += " unofficial: runs that change the track's protocol or miss frames, not ranked."
    if board.published:
        text += " paper: the values the paper prints, with its marks."
    return f"\\multicolumn{{{width}}}{{l}}{{\\footnotesize {text}}} \\\\"


# format -> (media type, renderer)
FORMATS: dict[str, tuple[str, Callable[[LeaderboardOut], str]]] = {
    "json": ("application/json", lambda board: board.model_dump_json()),
    "csv": ("text/csv; charset=utf-8", to_csv),
    "latex": ("text/x-tex; charset=utf-8", to_latex),
}
