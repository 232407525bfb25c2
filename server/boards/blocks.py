"""Rows kept in an order as a tuple of blocks, each block a dict of equal-length arrays (one per column), never
changed in place (server.boards.live keeps a board's rows and its rank indexes so).

A change copies only the blocks it lands in, so it costs the block's size, not the number of rows kept, and a
reader holding an earlier `Blocks` reads it unchanged while a request makes the next one. A whole column is
joined once per `Blocks` when a reader asks for it; a few rows are read from their blocks.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import Literal

import numpy as np

BLOCK = 4096  # rows per block: a block split when an insert takes it past twice this


class Blocks:
    """Rows 0 .. len-1 in order; `parts` the blocks (one empty block when there are no rows), `starts` the
    position of each block's first row followed by the number of rows."""

    __slots__ = ("parts", "starts", "block", "_whole", "_last")

    def __init__(self, parts: tuple[dict[str, np.ndarray], ...], block: int) -> None:
        self.parts = parts
        self.block = block
        first = next(iter(parts[0].values()), None)
        lengths = [len(next(iter(p.values()))) for p in parts] if first is not None else [0]
        self.starts = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        self._whole: dict[str, np.ndarray] = {}
        self._last: dict = {}  # per column (or tuple of columns), each block's last value

    @classmethod
    def of(cls, columns: dict[str, np.ndarray], block: int = BLOCK) -> Blocks:
        """Whole columns (equal lengths) cut into blocks of `block` rows."""
        n = len(next(iter(columns.values()))) if columns else 0
        cuts = range(0, n, block) if n else [0]
        return cls(tuple({k: v[i : i + block] for k, v in columns.items()} for i in cuts), block)

    def __len__(self) -> int:
        return int(self.starts[-1])

    @property
    def names(self) -> list[str]:
        return list(self.parts[0])

    def column(self, name: str) -> np.ndarray:
        """The whole column, joined once (readers share it; nobody writes to it)."""
        found = self._whole.get(name)
        if found is None:
            arrays = [p[name] for p in self.parts]
            found = arrays[0] if len(arrays) == 1 else np.concatenate(arrays)
            found.flags.writeable = False
            self._whole[name] = found
        return found

    def take(self, name: str, positions: np.ndarray | Sequence[int]) -> np.ndarray:
        """The column's values at these positions, from their blocks (or from the whole column once joined)."""
        at = np.asarray(positions, dtype=np.int64)
        whole = self._whole.get(name)
        if whole is not None or len(self.parts) == 1:
            return (whole if whole is not None else self.parts[0][name])[at]
        if len(at) * 64 > len(self):  # a large share of the rows: one join, then one gather
            return self.column(name)[at]
        block = np.searchsorted(self.starts, at, side="right") - 1
        out = np.empty(len(at), dtype=self.parts[0][name].dtype)
        for b in np.unique(block).tolist():
            chosen = block == b
            out[chosen] = self.parts[b][name][at[chosen] - self.starts[b]]
        return out

    def with_column(self, name: str, values: np.ndarray) -> Blocks:
        """These rows with one more column (values in the rows' order)."""
        cuts = self.starts[1:-1].tolist()
        pieces = np.split(np.asarray(values), cuts) if cuts else [np.asarray(values)]
        return Blocks(tuple({**p, name: piece} for p, piece in zip(self.parts, pieces)), self.block)

    def mapped(self, name: str, change) -> Blocks:
        """These rows with column `name` replaced by change(its values), block by block (every block copied)."""
        return Blocks(tuple({**p, name: change(p[name])} for p in self.parts), self.block)

    def delete(self, positions: np.ndarray) -> Blocks:
        """These rows without the rows at `positions` (distinct)."""
        at = np.unique(np.asarray(positions, dtype=np.int64))
        if not len(at):
            return self
        block = np.searchsorted(self.starts, at, side="right") - 1
        parts = list(self.parts)
        for b in np.unique(block).tolist():
            local = at[block == b] - self.starts[b]
            parts[b] = {k: np.delete(v, local) for k, v in parts[b].items()}
        kept = tuple(p for p in parts if len(next(iter(p.values()))))
        return Blocks(kept or (parts[0],), self.block)

    def insert(self, positions: np.ndarray, rows: dict[str, np.ndarray]) -> Blocks:
        """These rows with `rows` inserted before `positions` of the rows as they are (np.insert's meaning:
        non-decreasing positions, equal ones in the order given); a block past twice the block size is split."""
        at = np.asarray(positions, dtype=np.int64)
        if not len(at):
            return self
        last = len(self.parts) - 1
        block = np.minimum(np.searchsorted(self.starts, at, side="right") - 1, last)
        parts = list(self.parts)
        for b in reversed(np.unique(block).tolist()):  # from the last: a split block leaves earlier ones in place
            chosen = np.flatnonzero(block == b)
            local = at[chosen] - self.starts[b]
            grown = {k: np.insert(v, local, np.asarray(rows[k])[chosen]) for k, v in parts[b].items()}
            n = len(next(iter(grown.values())))
            pieces = range(0, n, self.block) if n > 2 * self.block else [0]
            size = self.block if n > 2 * self.block else n
            parts[b : b + 1] = [{k: v[i : i + size] for k, v in grown.items()} for i in pieces]
        return Blocks(tuple(parts), self.block)

    def lower_bound(self, name: str, values: np.ndarray, side: Literal["left", "right"] = "left") -> np.ndarray:
        """np.searchsorted over a column kept in ascending order, block by block: where each value would go."""
        found = np.asarray(values)
        if not len(self):
            return np.zeros(len(found), dtype=np.int64)
        lasts = self._lasts(name)
        block = np.searchsorted(lasts, found, side=side)  # the first block whose last value is past the value
        out = np.full(len(found), len(self), dtype=np.int64)
        for b in np.unique(block[block < len(self.parts)]).tolist():
            chosen = block == b
            out[chosen] = self.starts[b] + np.searchsorted(self.parts[b][name], found[chosen], side=side)
        return out

    def _lasts(self, name: str) -> np.ndarray:
        """Each block's last value of column `name` (kept: the blocks never change)."""
        found = self._last.get(name)
        if found is None:
            found = self._last[name] = np.array([p[name][-1] for p in self.parts])
        return found

    def lex_bound(self, names: tuple[str, ...], key: tuple[int, ...]) -> int:
        """Where a row with these values of the columns `names` goes among rows kept in ascending order of those
        columns compared in turn (the first position whose row is not before it)."""
        if not len(self):
            return 0
        lasts = self._last.get(names)
        if lasts is None:
            lasts = self._last[names] = [tuple(int(p[name][-1]) for name in names) for p in self.parts]
        b = bisect.bisect_left(lasts, key)  # the first block whose last row is not before the key
        if b == len(self.parts):
            return len(self)
        part = self.parts[b]
        lo, hi = 0, len(part[names[0]])
        for name, value in zip(names, key):  # narrow to the rows equal so far, then to the next column's place
            column = part[name][lo:hi]
            lo, hi = lo + int(np.searchsorted(column, value, "left")), lo + int(np.searchsorted(column, value, "right"))
        return int(self.starts[b]) + lo

    def find(self, name: str, values: np.ndarray) -> np.ndarray:
        """The positions (ascending) of the rows whose column `name` holds one of `values`."""
        wanted = np.asarray(values)
        if not len(wanted):
            return np.empty(0, dtype=np.int64)
        if len(wanted) <= 16:  # a comparison per value costs a block less than np.isin's setup

            def hit(values: np.ndarray) -> np.ndarray:
                return np.logical_or.reduce([values == w for w in wanted.tolist()])
        else:

            def hit(values: np.ndarray) -> np.ndarray:
                return np.isin(values, wanted)

        found = [self.starts[b] + np.flatnonzero(hit(p[name])) for b, p in enumerate(self.parts)]
        return np.concatenate(found).astype(np.int64)
