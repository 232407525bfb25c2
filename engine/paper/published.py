"""The numbers the paper printed, one data file (published.json) read into typed rows.

Every value keeps its table and row, so a board cell or a `nerfslam paper` cell can say where it comes from.
Metric keys are engine.metrics.catalog's; `field`, `renderer` and `structure` are config types, so a
measured run finds its published row by the same types (`PublishedTable.row_for`).
"""

from __future__ import annotations

import json
import dataclasses
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Literal

from engine.metrics.catalog import METRICS

DATA_FILE = Path(__file__).with_name("published.json")
Mark = Literal["best", "second", "third"]


@dataclass(frozen=True)
class PublishedRow:
    """One printed row: a method of ours (field x renderer, structure where the table fixes it) or another
    system's (`method`, `cite`), with its printed values and marks."""

    table: str
    row: str
    values: dict[str, float | None]
    field: str | None = None
    renderer: str | None = None
    structure: str | None = None
    method: str | None = None
    cite: str | None = None
    scenario: str | None = None
    marks: dict[str, Mark] = dataclasses.field(default_factory=dict)
    top_mark: int | None = None
    extra: dict[str, str] = dataclasses.field(default_factory=dict)
    note: str | None = None

    @property
    def is_baseline(self) -> bool:
        """Another system's row (NICE-SLAM, Co-SLAM): never one of this engine's F x G."""
        return self.method is not None


@dataclass(frozen=True)
class PublishedTable:
    key: str
    label: str
    number: int
    title: str
    columns: tuple[str, ...]
    rows: tuple[PublishedRow, ...]
    scenario: str | None = None

    def row_for(self, field_type: str, renderer_type: str) -> PublishedRow | None:
        """The printed row of one F x G of this engine, if the table has it."""
        for row in self.rows:
            if not row.is_baseline and row.field == field_type and row.renderer == renderer_type:
                return row
        return None


_ROW_KEYS = {
    "row",
    "values",
    "field",
    "renderer",
    "structure",
    "method",
    "cite",
    "scenario",
    "marks",
    "top_mark",
    "note",
}


def _read_row(table: str, raw: dict, columns: tuple[str, ...], extra_columns: tuple[str, ...]) -> PublishedRow:
    values = raw["values"]
    unknown = set(values) - set(columns)
    if unknown:
        raise ValueError(f"{DATA_FILE.name}: {table} / {raw['row']}: values {sorted(unknown)} are not its columns")
    bad_marks = set(raw.get("marks", {})) - set(columns)
    if bad_marks:
        raise ValueError(f"{DATA_FILE.name}: {table} / {raw['row']}: marks {sorted(bad_marks)} are not its columns")
    return PublishedRow(
        table=table,
        extra={k: str(raw[k]) for k in extra_columns if k in raw},
        **{k: raw[k] for k in _ROW_KEYS if k in raw},
    )


@cache
def tables() -> dict[str, PublishedTable]:
    """Every table of the data file, by key (table3, table4, sota, ...)."""
    doc = json.loads(DATA_FILE.read_text())
    out: dict[str, PublishedTable] = {}
    for key, raw in doc["tables"].items():
        columns = tuple(raw["columns"])
        catalog_columns = [c for c in columns if c in METRICS]
        if len(catalog_columns) != len(columns) and not raw.get("free_columns"):
            unknown = [c for c in columns if c not in METRICS]
            raise ValueError(f"{DATA_FILE.name}: {key}: columns {unknown} are not metrics of engine.metrics.catalog")
        extra = tuple(raw.get("extra_columns", ()))
        rows = tuple(_read_row(key, r, columns, extra) for r in raw["rows"])
        out[key] = PublishedTable(
            key=key,
            label=raw["label"],
            number=raw["number"],
            title=raw["title"],
            columns=columns,
            rows=rows,
            scenario=raw.get("scenario"),
        )
    return out


def table(key: str) -> PublishedTable:
    found = tables().get(key)
    if found is None:
        raise KeyError(f"no table {key!r} in {DATA_FILE.name}; tables: {', '.join(tables())}")
    return found


def for_scenario(scenario: str) -> list[PublishedRow]:
    """The printed rows a board of `scenario` shows: its leaderboard table's rows, then the baselines of the
    comparison tables that name this scenario (NICE-SLAM on lab, Co-SLAM on practical)."""
    rows: list[PublishedRow] = []
    for t in tables().values():
        if t.scenario == scenario:
            rows.extend(t.rows)
    for t in tables().values():
        if t.scenario is None:
            rows.extend(r for r in t.rows if r.is_baseline and r.scenario == scenario)
    return rows
