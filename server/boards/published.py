"""The paper's printed rows on a board (engine/paper/published.json), and the printed row a measured one
compares with.

They are shown on the paper track of the scenarios the paper's Tables 3 and 4 rank (lab, practical), beside
the measured rows and never ranked against them: the paper's numbers were made on its hardware and its
code, and a measured run of the same F x G shows its difference to them instead.
"""

from __future__ import annotations

from engine.labels import Labels, describe
from engine.paper import published
from engine.paper.published import PublishedRow
from server.schemas import MethodLabels, PublishedCell, PublishedRowOut

PUBLISHED_TRACK = "paper"  # the protocol the paper's numbers were made with


def rows_for(scenario: str, sequence: str | None, track: str) -> list[PublishedRow]:
    """The printed rows a board shows: its scenario's, on the paper track of a whole-scenario board (the paper
    prints means over the sequences only)."""
    if sequence is not None or track != PUBLISHED_TRACK:
        return []
    return published.for_scenario(scenario)


def labels_of(row: PublishedRow) -> Labels | None:
    if row.is_baseline:
        return None
    field = {"type": row.field, **({"structure": row.structure} if row.structure else {})}
    return describe({"field": field, "renderer": {"type": row.renderer}})


def matching(rows: list[PublishedRow], labels: Labels | None) -> PublishedRow | None:
    """The printed row of the same F x G (and structure, where the table fixes one) as `labels`."""
    if labels is None:
        return None
    for row in rows:
        printed = labels_of(row)
        if printed is None or (printed.field, printed.renderer) != (labels.field, labels.renderer):
            continue
        if row.structure is None or printed.structure == labels.structure:
            return row
    return None


def method_labels(labels: Labels | None) -> MethodLabels | None:
    if labels is None:
        return None
    return MethodLabels(
        renderer=labels.renderer, representation=labels.field, structure=labels.structure, dims=labels.dims
    )


def table_name(row: PublishedRow) -> str:
    return f"Table {published.table(row.table).number}"


def row_out(row: PublishedRow, keys: list[str]) -> PublishedRowOut:
    """A printed row with the board's columns that its table prints."""
    return PublishedRowOut(
        table=table_name(row),
        row=row.row,
        labels=method_labels(labels_of(row)),
        method=row.method,
        cite=row.cite,
        top_mark=row.top_mark,
        cells={k: PublishedCell(value=row.values[k], mark=row.marks.get(k)) for k in keys if k in row.values},
    )
