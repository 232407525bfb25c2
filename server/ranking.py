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


def mean_array(values: np.ndarray) -> np.ndarray:
    """Per row of a [runs, sequences] array (NaN where a sequence has no value): the mean over its sequences,
    NaN where any of them lacks a finite value (or there are none). A whole board at once."""
    runs, sequences = values.shape
    if sequences == 0:
        return np.full(runs, math.nan)
    finite = np.isfinite(values)
    return np.where(finite.all(axis=1), np.where(finite, values, 0.0).mean(axis=1), math.nan)


def _or_nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def mean_over_sequences(
    per_sequence: Sequence[Mapping[str, float | None]], keys: Sequence[str]
) -> dict[str, float | None]:
    """Mean of each key over the sequences of one run (mean_array), None where it has none."""
    rows = [[_or_nan(seq.get(key)) for seq in per_sequence] for key in keys]
    values = np.array(rows, dtype=np.float64).reshape(len(keys), len(per_sequence))
    return {k: None if math.isnan(m) else m for k, m in zip(keys, mean_array(values).tolist())}


def display_round(values: np.ndarray, precision: int) -> np.ndarray:
    """values rounded as their display ("{:.{precision}f}") rounds them, a whole column at once.

    numpy rounds by scaling, which can land a value lying just off a half on the other side of it (2.675 is
    stored as 2.67499..., which the display shows as 2.67 and numpy rounds to 2.68); the few values within
    float error of a half are rounded by Python's exact decimal round instead."""
    rounded = np.round(values, precision)
    scaled = values * 10.0**precision
    near_half = np.flatnonzero(np.abs(scaled - np.floor(scaled) - 0.5) < 1e-6)
    for i in near_half.tolist():
        rounded[i] = round(float(values[i]), precision)
    return rounded


def rank_array(values: np.ndarray, direction: Direction, precision: int) -> np.ndarray:
    """Competition ranks (1, 1, 3) of a column by direction, compared after display rounding; 0 where the value
    is NaN (unranked). O(n log n) in numpy: boards hold thousands of runs."""
    sign = 1.0 if direction == "lower" else -1.0
    keys = sign * display_round(np.asarray(values, dtype=np.float64), precision)
    finite = np.isfinite(keys)
    ordered = np.sort(keys[finite])
    # rank = 1 + how many values are strictly better
    return np.where(finite, 1 + np.searchsorted(ordered, np.where(finite, keys, 0.0), side="left"), 0)


def rank_values(values: Sequence[float | None], direction: Direction, precision: int) -> list[int | None]:
    """rank_array of a list, None for None."""
    ranks = rank_array(np.array([_or_nan(v) for v in values], dtype=np.float64), direction, precision)
    return [None if r == 0 else r for r in ranks.tolist()]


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


def top_marks_array(ranks: np.ndarray, marked_ranks: Sequence[int], n: int = 5) -> np.ndarray:
    """The paper's "top n by ranking count" superscript of each row of a [rows, columns] rank matrix (0 =
    unranked), 0 outside the top n; ties share. A row's score is (marked places, firsts, seconds, thirds),
    compared lexicographically."""
    rows, cols = ranks.shape
    placed = (ranks > 0) & (ranks <= np.asarray(marked_ranks, dtype=np.int64)[None, :])
    base = cols + 1  # every count lies in 0..cols: one integer per score keeps the lexicographic order
    score = placed.sum(axis=1)
    for place in (1, 2, 3):
        score = score * base + (placed & (ranks == place)).sum(axis=1)
    ordered = np.sort(score)
    top = 1 + rows - np.searchsorted(ordered, score, side="right")  # 1 + rows with a strictly higher score
    return np.where(placed.any(axis=1) & (top <= n), top, 0)


def top_marks(
    table_ranks: Sequence[Mapping[str, int | None]], columns: Sequence[RankColumn], n: int = 5
) -> list[int | None]:
    """top_marks_array of rank dicts (None = unranked), None outside the top n."""
    matrix = np.array([[r.get(c.key) or 0 for c in columns] for r in table_ranks], dtype=np.int64).reshape(
        len(table_ranks), len(columns)
    )
    tops = top_marks_array(matrix, [c.marked_ranks for c in columns], n)
    return [None if t == 0 else t for t in tops.tolist()]
