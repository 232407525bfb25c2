"""Leaderboard ranking as pure functions (no database, no I/O).

- A run's score on a scenario is the mean of each metric over the scenario's sequences; a metric missing on
  any sequence gives no score for that column (shown as "-", never ranked).
- Per column, ranks follow the metric's direction on values rounded to the column's display precision, so
  equal-looking numbers share a rank; ties share the rank and the next rank is skipped (1, 1, 3).
- Marks: rank 1 "best", 2 "second", 3 "third", only up to the column group's `marked_ranks`
  (the paper's Table 3 marks two places, Table 4 marks a third place in its target columns).
- Top-5 marks: rows ordered by how many marked places they hold, ties broken by their count of firsts,
  then of seconds, then of thirds; the first five such rows get 1..5 (rows with no marked place get none).
  This reproduces the superscripts of the paper's Table 3.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

Direction = Literal["lower", "higher"]
MARK_NAMES = {1: "best", 2: "second", 3: "third"}


@dataclass(frozen=True)
class RankColumn:
    key: str
    direction: Direction
    precision: int
    marked_ranks: int = 2


def means_over_sequences(values: np.ndarray) -> list[float | None]:
    """Per row of a [runs, sequences] array (NaN where a sequence has no value): the mean over its sequences,
    None where any of them lacks a finite value (or there are none). A whole board at once."""
    runs, sequences = values.shape
    if sequences == 0:
        return [None] * runs
    finite = np.isfinite(values)
    means = np.where(finite, values, 0.0).mean(axis=1)
    return [float(m) if ok else None for m, ok in zip(means.tolist(), finite.all(axis=1).tolist())]


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def mean_over_sequences(
    per_sequence: Sequence[Mapping[str, float | None]], keys: Sequence[str]
) -> dict[str, float | None]:
    """Mean of each key over the sequences of one run (means_over_sequences)."""
    rows = [[_or_nan(seq.get(key)) for seq in per_sequence] for key in keys]
    values = np.array(rows, dtype=np.float64).reshape(len(keys), len(per_sequence))
    return dict(zip(keys, means_over_sequences(values)))


def rank_values(values: Sequence[float | None], direction: Direction, precision: int) -> list[int | None]:
    """Competition ranks (1, 1, 3) of values by direction, compared after rounding; None stays unranked."""
    sign = 1.0 if direction == "lower" else -1.0
    keys = [None if v is None else sign * round(float(v), precision) for v in values]
    ordered = sorted(k for k in keys if k is not None)
    # rank = 1 + how many values are strictly better (O(n log n), boards hold thousands of runs)
    return [None if k is None else 1 + bisect.bisect_left(ordered, k) for k in keys]


def rank_table(
    rows: Sequence[Mapping[str, float | None]], columns: Sequence[RankColumn]
) -> list[dict[str, int | None]]:
    """Per row, the rank of each column's value among all rows."""
    ranks: list[dict[str, int | None]] = [{} for _ in rows]
    for col in columns:
        for row_ranks, rank in zip(ranks, rank_values([r.get(col.key) for r in rows], col.direction, col.precision)):
            row_ranks[col.key] = rank
    return ranks


def marks(ranks: Mapping[str, int | None], columns: Sequence[RankColumn]) -> dict[str, str | None]:
    """The display mark of each cell: best / second / third, up to the column's marked_ranks."""
    out: dict[str, str | None] = {}
    for col in columns:
        rank = ranks.get(col.key)
        out[col.key] = MARK_NAMES[rank] if rank is not None and rank <= col.marked_ranks else None
    return out


def top_marks(
    table_ranks: Sequence[Mapping[str, int | None]], columns: Sequence[RankColumn], n: int = 5
) -> list[int | None]:
    """The paper's "top n by ranking count" superscript of each row (None outside the top n); ties share."""

    def score(ranks: Mapping[str, int | None]) -> tuple[int, ...]:
        placed = [ranks.get(c.key) for c in columns]
        placed = [r for r, c in zip(placed, columns) if r is not None and r <= c.marked_ranks]
        return (len(placed), *(placed.count(place) for place in (1, 2, 3)))

    scores = [score(r) for r in table_ranks]
    ordered = sorted(scores)
    out: list[int | None] = []
    for s in scores:
        place = 1 + len(ordered) - bisect.bisect_right(ordered, s)  # 1 + rows with a strictly higher score
        out.append(place if s[0] > 0 and place <= n else None)
    return out
