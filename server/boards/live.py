"""A kept board read by an API process (server/boards/state.py keeps its rows): the rows in the board's order
(the database's ordered index on the order key), their ranks and top-5 marks, and views of one page of rows.

Each process holds, per board, a `Mirror`: its current `Snapshot` of the rows' order, flags, labels and the means
it was asked for, as blocks of arrays (server.boards.blocks), and per ranked column the rounded means in order
(`RankIndex`: a rank is a binary search). When the board epoch moves, the mirror reads only the rows changed
since (board_row.version) and makes the next snapshot from them, copying only the blocks they land in: the work
of a change does not grow with the board, and requests reading the last snapshot go on while it is made. A page's
rows are built by server.boards.build and server.boards.view from their own runs, so a page shows what the full
board would, its ranks and marks from the indexes.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.labels import FIELD_ORDER, position
from server import models, ranking
from server.boards import blocks, published
from server.boards.blocks import Blocks
from server.boards.build import MIXED, build_board
from server.boards.view import EXTRA_GROUP, RankedRow, View, column_out, extra_column, rank_columns, row_out, view
from server.scenarios import Column, ScenarioSpec
from server.schemas import LeaderboardOut

EXTERNAL = "External"  # server.routers.pages.common.EXTERNAL: an external result's G and F
BULK = 2_000  # changed rows past which a mirror is read again whole
MEMO = 64  # derived things a mirror keeps across epochs
BUILT = 4096  # rows as built from their runs a mirror keeps across epochs (a page shows 100)


def _column_keys(values: np.ndarray, direction: str, precision: int) -> np.ndarray:
    """The values as server.ranking.rank_array compares them: lower is better, after display rounding."""
    sign = 1.0 if direction == "lower" else -1.0
    return sign * ranking.display_round(np.asarray(values, dtype=np.float64), precision)


class RankIndex:
    """The ranked rows (official and complete, with a value) of one column by their rounded mean, ascending
    (better first), as blocks of keys and row ids; never changed in place (`changed` makes the next one)."""

    def __init__(self, rows: Blocks) -> None:
        self.rows = rows

    @classmethod
    def of(cls, keys: np.ndarray, ids: np.ndarray, block: int) -> RankIndex:
        finite = np.isfinite(keys)
        keys, ids = keys[finite], ids[finite]
        order = np.argsort(keys, kind="stable")
        return cls(Blocks.of({"key": keys[order], "id": ids[order]}, block))

    def __len__(self) -> int:
        return len(self.rows)

    def ranks(self, keys: np.ndarray) -> np.ndarray:
        """1 + the number of ranked rows better than each key."""
        return 1 + self.rows.lower_bound("key", keys)

    def placed(self, marked: int) -> tuple[np.ndarray, np.ndarray]:
        """The ids of the rows whose rank is at most `marked`, and those ranks."""
        end = len(self)
        if end > marked:
            end = int(self.rows.lower_bound("key", self.rows.take("key", [marked - 1]), "right")[0])
        first = np.arange(end)
        return self.rows.take("id", first), self.ranks(self.rows.take("key", first))

    def changed(self, gone: Iterable[tuple[float, int]], new: Iterable[tuple[float, int]]) -> RankIndex:
        """The index without the rows `gone` and with the rows `new` (key, row id; a NaN key: not ranked)."""
        rows = self.rows
        out = []
        for key, row_id in gone:
            if math.isnan(key):
                continue
            lo = int(rows.lower_bound("key", np.array([key]))[0])
            hi = int(rows.lower_bound("key", np.array([key]), "right")[0])
            found = np.flatnonzero(rows.take("id", np.arange(lo, hi)) == row_id)
            if len(found):
                out.append(lo + int(found[0]))
        rows = rows.delete(np.array(out, dtype=np.int64))
        added = sorted((key, row_id) for key, row_id in new if not math.isnan(key))
        if added:
            keys = np.array([k for k, _ in added], dtype=np.float64)
            rows = rows.insert(
                rows.lower_bound("key", keys, "right"), {"key": keys, "id": np.array([i for _, i in added])}
            )
        return RankIndex(rows)


_FLAGS = ("id", "order_key", "official", "complete", "version")
TEXT = ("hardware", "kind", "renderer", "field", "structure")  # kept as codes into a table per mirror
ORDER = ("prefix", "created", "lead")  # the board's order, as columns compared in turn


def _split(order_key: bytes) -> tuple[bytes, int, int]:
    """An order key (server.boards.state._encode of row_order) as its prefix (failures and labels: few distinct
    ones on a board), its first run's time and its lead run; compared in that order, as the whole key is."""
    key = bytes(order_key)
    return key[:-16], int.from_bytes(key[-16:-8], "big"), int.from_bytes(key[-8:], "big") - 2**62


class _Columns:
    """One kind of a snapshot's columns by name (codes of a text column, means of a metric), each whole."""

    def __init__(self, rows: Blocks, kind: str) -> None:
        self.rows, self.kind = rows, kind

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows.column(f"{self.kind}:{name}")

    def __contains__(self, name: str) -> bool:
        return f"{self.kind}:{name}" in self.rows.names


class Snapshot:
    """The live rows of one board in its order as of board epoch `version`, never changed: per row its id, order
    (prefix code, first run's time, lead run), flags, label codes and the means asked for (whole columns joined
    on first use), and the rank indexes over them."""

    def __init__(
        self, mirror: Mirror, version: int, rows: Blocks, prefixes: list[bytes], indexes: dict | None = None
    ) -> None:
        self.mirror = mirror
        self.version = version
        self.rows = rows
        self.prefixes = prefixes  # sorted: a row's prefix code is its index here
        self.indexes: dict[tuple[str | None, str], RankIndex] = indexes or {}  # (hardware, column key)
        self.codes = _Columns(rows, "code")
        self.values = _Columns(rows, "value")

    def __len__(self) -> int:
        return len(self.rows)

    def moved(self, version: int, rows: Blocks | None = None) -> Snapshot:
        """These rows (or `rows`: the same rows with more columns) as of board epoch `version`, with the same
        prefixes and indexes."""
        rows = self.rows if rows is None else rows
        return Snapshot(self.mirror, version, rows, self.prefixes, dict(self.indexes))

    @property
    def ids(self) -> np.ndarray:
        return self.rows.column("id")

    @property
    def official(self) -> np.ndarray:
        return self.rows.column("official")

    @property
    def complete(self) -> np.ndarray:
        return self.rows.column("complete")

    def take(self, name: str, positions: np.ndarray | Sequence[int]) -> np.ndarray:
        """Column `name` (id, lead, row_version, official, complete, value:<key>, ...) at these positions."""
        return self.rows.take(name, positions)

    @property
    def tables(self) -> dict[str, list[str | None]]:
        return self.mirror.tables

    def memo(self, key: Any, make: Callable[[], Any]) -> Any:
        return self.mirror.memo(key, make)

    def shown(self, hardware: str | None) -> np.ndarray:
        """A mask of the rows a view over `hardware` (None: every machine) holds."""
        if hardware is None:
            return np.ones(len(self), dtype=bool)
        return self.codes["hardware"] == self.mirror.lookup["hardware"].get(hardware, -1)

    def index(self, hardware: str | None, key: str, direction: str, precision: int) -> RankIndex:
        found = self.indexes.get((hardware, key))
        if found is None:
            ranked = self.official & self.complete & self.shown(hardware)
            keys = _column_keys(self.values[key][ranked], direction, precision)
            found = RankIndex.of(keys, self.ids[ranked], self.rows.block)
            with self.mirror.lock:  # a refresh carries the indexes of the snapshot it starts from
                self.indexes[(hardware, key)] = found
                self.mirror.columns[key] = (direction, precision)
        return found


class _Recent:
    """At most `size` values by key, the least recently read leaving first (dict operations: safe between
    threads under the GIL)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._values: dict[Any, Any] = {}

    def get(self, key: Any) -> Any:
        found = self._values.pop(key, None)
        if found is not None:
            self._values[key] = found  # read last, so it leaves last
        return found

    def put(self, key: Any, value: Any) -> None:
        self._values[key] = value
        while len(self._values) > self.size:
            self._values.pop(next(iter(self._values)), None)


class Mirror:
    """One board's rows as this process last read them (`snapshot`), made anew from the rows changed at each
    board epoch; the label tables (codes only grow), and what is derived from some rows' content."""

    def __init__(self, board_id: int | None, block: int | None = None) -> None:
        self.board_id = board_id
        self.block = blocks.BLOCK if block is None else block  # read here: tests make it small
        self.tables: dict[str, list[str | None]] = {name: [] for name in TEXT}
        self.lookup: dict[str, dict[str | None, int]] = {name: {} for name in TEXT}
        self.columns: dict[str, tuple[str, int]] = {}  # key -> (direction, precision) of the indexes
        self.lock = threading.Lock()  # one request at a time makes the next snapshot
        self._memo = _Recent(MEMO)  # what is derived from some rows' content (keyed by their versions)
        self._built = _Recent(BUILT)  # rows as built from their runs, with their views (LiveView.rows)
        self.snapshot = Snapshot(self, -1, self._empty([]), [])

    @property
    def version(self) -> int:
        return self.snapshot.version

    def built_rows(self, keys: Sequence[tuple]) -> dict[tuple, tuple[View, RankedRow]]:
        """The rows of these keys (row id, version, columns, hardware) kept as built, each with its view."""
        found = {key: self._built.get(key) for key in keys}
        return {key: kept for key, kept in found.items() if kept is not None}

    def keep_built(self, rows: dict[tuple, tuple[View, RankedRow]]) -> None:
        for key, row in rows.items():
            self._built.put(key, row)

    def memo(self, key: Any, make: Callable[[], Any]) -> Any:
        """make(), kept while its key (which names the rows it read and their versions) is among the last MEMO."""
        found = self._memo.get(key)
        if found is None:
            found = make()
            self._memo.put(key, found)
        return found

    def _empty(self, keys: Sequence[str]) -> Blocks:
        columns: dict[str, np.ndarray] = {
            "id": np.empty(0, np.int64),
            "prefix": np.empty(0, np.int32),
            "created": np.empty(0, np.int64),
        }
        columns |= {"lead": np.empty(0, np.int64), "row_version": np.empty(0, np.int64)}
        columns |= {"official": np.empty(0, bool), "complete": np.empty(0, bool)}
        columns |= {f"code:{name}": np.empty(0, np.int32) for name in TEXT}
        columns |= {f"value:{key}": np.empty(0, np.float64) for key in keys}
        return Blocks.of(columns, self.block)

    def code(self, name: str, value: str | None) -> int:
        found = self.lookup[name].get(value)
        if found is None:
            self.tables[name].append(value)  # before the lookup names it: a reader never sees a code unnamed
            found = self.lookup[name][value] = len(self.tables[name]) - 1
        return found

    def _keys(self) -> list[str]:
        return [name.split(":", 1)[1] for name in self.snapshot.rows.names if name.startswith("value:")]

    # reading from the database (the caller holds the lock)

    def _query(self, *columns):
        table = models.BoardRow.__table__
        return select(*(table.c[c] for c in columns)).where(table.c.board_id == self.board_id, table.c.n > 0)

    def load(self, session: Session, version: int) -> None:
        """Every live row, in the board's order (the ordered index on the order key)."""
        keys = self._keys()
        self.columns = {}
        if self.board_id is None:
            self.snapshot = Snapshot(self, version, self._empty(keys), [])
            return
        table = models.BoardRow.__table__
        found = session.execute(self._query(*_FLAGS, *TEXT, *keys).order_by(table.c.order_key)).all()
        n = len(found)
        split = [_split(row[1]) for row in found]
        prefixes = sorted({p for p, _, _ in split})
        codes = {p: i for i, p in enumerate(prefixes)}
        columns: dict[str, np.ndarray] = {
            "id": np.fromiter((row[0] for row in found), dtype=np.int64, count=n),
            "prefix": np.fromiter((codes[p] for p, _, _ in split), dtype=np.int32, count=n),
            "created": np.fromiter((c for _, c, _ in split), dtype=np.int64, count=n),
            "lead": np.fromiter((lead for _, _, lead in split), dtype=np.int64, count=n),
            "official": np.fromiter((row[2] for row in found), dtype=bool, count=n),
            "complete": np.fromiter((row[3] for row in found), dtype=bool, count=n),
            "row_version": np.fromiter((row[4] for row in found), dtype=np.int64, count=n),
        }
        for i, name in enumerate(TEXT, start=len(_FLAGS)):
            columns[f"code:{name}"] = np.fromiter((self.code(name, row[i]) for row in found), np.int32, count=n)
        for i, key in enumerate(keys, start=len(_FLAGS) + len(TEXT)):
            columns[f"value:{key}"] = np.fromiter((math.nan if r[i] is None else r[i] for r in found), np.float64, n)
        rows = Blocks.of(columns, self.block) if n else self._empty(keys)
        self.snapshot = Snapshot(self, version, rows, prefixes)

    def need(self, session: Session, keys: Sequence[str]) -> None:
        """Read the means of `keys` not held yet (a snapshot with them, at the same epoch)."""
        snapshot = self.snapshot
        missing = [k for k in keys if k not in snapshot.values]
        if not missing:
            return
        rows = snapshot.rows
        if self.board_id is None or not len(rows):
            for k in missing:
                rows = rows.with_column(f"value:{k}", np.full(len(rows), math.nan))
        else:
            found = session.execute(self._query("id", *missing)).all()
            ids = np.fromiter((r[0] for r in found), dtype=np.int64, count=len(found))
            where = np.argsort(ids)
            at = where[np.searchsorted(ids[where], snapshot.ids)]
            for i, key in enumerate(missing, start=1):
                column = np.fromiter((math.nan if r[i] is None else r[i] for r in found), np.float64, len(found))
                rows = rows.with_column(f"value:{key}", column[at])
        self.snapshot = snapshot.moved(snapshot.version, rows)

    def refresh(self, session: Session, board_id: int | None, version: int) -> None:
        """Catch up with board epoch `version`: the rows changed since, moved into place."""
        if board_id != self.board_id or self.version < 0:
            self.board_id = board_id
            self.load(session, version)
            return
        snapshot = self.snapshot
        if self.board_id is None:
            self.snapshot = snapshot.moved(version)
            return
        table = models.BoardRow.__table__
        keys = self._keys()
        changed = session.execute(
            select(table.c.n, *(table.c[c] for c in (*_FLAGS, *TEXT, *keys))).where(
                table.c.board_id == self.board_id, table.c.version > snapshot.version
            )
        ).all()
        if len(changed) > BULK:
            self.load(session, version)
            return
        self.snapshot = self._moved(snapshot, changed, keys, version) if changed else snapshot.moved(version)

    def _indexed(self, snapshot: Snapshot, at: np.ndarray, hardware: str | None) -> np.ndarray:
        """Which of the rows at these positions an index over `hardware` ranks."""
        ranked = snapshot.take("official", at) & snapshot.take("complete", at)
        if hardware is None:
            return ranked
        return ranked & (snapshot.take("code:hardware", at) == self.lookup["hardware"].get(hardware, -1))

    def _moved(self, snapshot: Snapshot, changed: Sequence[Any], keys: Sequence[str], version: int) -> Snapshot:
        """The next snapshot: the changed rows taken out (of the blocks and the rank indexes) and the live ones
        put in their place."""
        rows = snapshot.rows
        gone = rows.find("id", np.array([r[1] for r in changed], dtype=np.int64))
        live = [r for r in changed if r[0] > 0]
        columns: dict[str, np.ndarray] = {}
        if live:
            columns = {
                "id": np.array([r[1] for r in live], dtype=np.int64),
                "official": np.array([r[3] for r in live], dtype=bool),
                "complete": np.array([r[4] for r in live], dtype=bool),
                "row_version": np.array([r[5] for r in live], dtype=np.int64),
            }
            for i, name in enumerate(TEXT, start=len(_FLAGS) + 1):
                columns[f"code:{name}"] = np.array([self.code(name, r[i]) for r in live], dtype=np.int32)
            for i, key in enumerate(keys, start=len(_FLAGS) + len(TEXT) + 1):
                columns[f"value:{key}"] = np.array([math.nan if r[i] is None else r[i] for r in live], np.float64)
        indexes = {}
        for (hardware, key), index in snapshot.indexes.items():
            direction, precision = self.columns[key]
            out = gone[self._indexed(snapshot, gone, hardware)]
            old = zip(_column_keys(snapshot.take(f"value:{key}", out), direction, precision).tolist(),
                      snapshot.take("id", out).tolist())  # fmt: skip
            new: list[tuple[float, int]] = []
            if live:
                ranked = columns["official"] & columns["complete"]
                if hardware is not None:
                    ranked &= columns["code:hardware"] == self.lookup["hardware"].get(hardware, -1)
                new = list(zip(_column_keys(columns[f"value:{key}"][ranked], direction, precision).tolist(),
                               columns["id"][ranked].tolist()))  # fmt: skip
            indexes[(hardware, key)] = index.changed(old, new)
        rows = rows.delete(gone)
        prefixes = snapshot.prefixes
        if live:
            split = [_split(r[2]) for r in live]
            for prefix, _, _ in split:  # a new prefix takes its place: the codes after it move up one
                at = bisect.bisect_left(prefixes, prefix)
                if at == len(prefixes) or prefixes[at] != prefix:
                    prefixes = [*prefixes[:at], prefix, *prefixes[at:]]
                    rows = rows.mapped("prefix", lambda codes, at=at: codes + (codes >= at))
            codes = {p: i for i, p in enumerate(prefixes)}
            columns["prefix"] = np.array([codes[p] for p, _, _ in split], dtype=np.int32)
            columns["created"] = np.array([c for _, c, _ in split], dtype=np.int64)
            columns["lead"] = np.array([lead for _, _, lead in split], dtype=np.int64)
            order = sorted(range(len(live)), key=lambda i: (codes[split[i][0]], split[i][1], split[i][2]))
            places = [rows.lex_bound(ORDER, (codes[split[i][0]], split[i][1], split[i][2])) for i in order]
            rows = rows.insert(np.array(places, dtype=np.int64), {k: v[order] for k, v in columns.items()})
        return Snapshot(self, version, rows, prefixes, indexes)


@dataclass
class LiveView:
    """One board's view (columns, hardware) over a snapshot of its rows: the rows in order, their ranks, and the rows of any
    set of them built as server.boards.view builds them."""

    spec: ScenarioSpec
    sequence: str | None
    track: str
    columns: list[Column]
    hardware_filter: str | None
    snapshot: Snapshot
    derived: dict[Any, Any] = field(default_factory=dict)

    @property
    def keys(self) -> list[str]:
        return [c.metric.key for c in self.columns]

    @property
    def extra(self) -> list[str]:
        return [c.metric.key for c in self.columns if c.group == EXTRA_GROUP]

    def remember(self, key: Any, make) -> Any:
        """What a reader derives from this view, made once while the board does not change."""
        found = self.derived.get(key)
        if found is None:
            found = self.derived[key] = make()
        return found

    def _mask(self) -> np.ndarray:
        return self.snapshot.shown(self.hardware_filter)

    def official_positions(self) -> np.ndarray:
        return self.remember("official", lambda: np.flatnonzero(self._mask() & self.snapshot.official))

    def unofficial_positions(self) -> np.ndarray:
        return self.remember("unofficial", lambda: np.flatnonzero(self._mask() & ~self.snapshot.official))

    @property
    def total(self) -> int:
        return len(self.official_positions())

    @property
    def unofficial_total(self) -> int:
        return len(self.unofficial_positions())

    @property
    def hardware(self) -> list[str]:
        def make() -> list[str]:
            table = self.snapshot.tables["hardware"]
            present = np.bincount(self.snapshot.codes["hardware"][self._mask()], minlength=len(table))
            return sorted(str(table[c]) for c in np.flatnonzero(present).tolist())

        return self.remember("hardware", make)

    @property
    def published(self) -> list[published.PublishedRow]:
        return published.rows_for(self.spec.slug, self.sequence, self.track)

    @property
    def rank_columns(self) -> list[ranking.RankColumn]:
        return rank_columns(self.columns)

    def _index(self, column: ranking.RankColumn) -> RankIndex:
        return self.snapshot.index(self.hardware_filter, column.key, column.direction, column.precision)

    def top_marks(self) -> dict[int, int]:
        """Row id -> its top-5 mark (ranking.top_marks_array over the layout's columns): only a row placed in
        some column can hold one, and every such row is among those the indexes place first."""

        def make() -> dict[int, int]:
            layout = [c for c, col in zip(self.rank_columns, self.columns) if col.group != EXTRA_GROUP]
            placed = [self._index(c).placed(c.marked_ranks) for c in layout]
            ids = sorted({int(i) for found, _ in placed for i in found.tolist()})
            if not ids:
                return {}
            # a row's rank in a column where it is not placed is past the marked ones: it counts as unranked
            row = {row_id: k for k, row_id in enumerate(ids)}
            ranks = np.zeros((len(ids), len(layout)), dtype=np.int64)
            for j, (found, at) in enumerate(placed):
                ranks[[row[i] for i in found.tolist()], j] = at
            tops = ranking.top_marks_array(ranks, [c.marked_ranks for c in layout])
            return {i: int(t) for i, t in zip(ids, tops.tolist()) if t}

        return self.remember("top", make)

    def rows(self, session: Session, positions: Sequence[int] | np.ndarray) -> list[tuple[View, RankedRow]]:
        """The rows at these positions of the board's order, built from their runs, with the board's ranks and
        marks, each with the view it was built in (row_out reads it)."""
        snapshot = self.snapshot
        at = np.asarray(positions, dtype=np.int64)
        ids = snapshot.take("id", at).tolist()
        leads = snapshot.take("lead", at).tolist()
        # a row as built from its runs stays right while the row does (its id and version): only ranks move, so
        # a new epoch builds only the rows it changed
        view_key = (tuple(self.keys), self.hardware_filter)
        keys = [(row_id, version, *view_key) for row_id, version in zip(ids, snapshot.take("row_version", at).tolist())]
        found = snapshot.mirror.built_rows(keys)
        missing = [k for k, key in enumerate(keys) if key not in found]
        if missing:
            page, by_lead = self._build(session, [ids[k] for k in missing])
            made = {keys[k]: (page, by_lead[leads[k]]) for k in missing}
            snapshot.mirror.keep_built(made)
            found |= made
        ranked = snapshot.take("official", at) & snapshot.take("complete", at)
        columns = {c.key: self._ranks(c, at, ranked) for c in self.rank_columns}
        tops = self.top_marks()
        out = []
        for k, (row_id, key) in enumerate(zip(ids, keys)):
            page, row = found[key]
            ranks = {name: ranks[k] for name, ranks in columns.items()}
            out.append((page, replace(row, ranks=ranks, top_mark=tops.get(row_id))))  # the kept row stays unranked
        return out

    def _build(self, session: Session, ids: list[int]) -> tuple[View, dict[int, RankedRow]]:
        """These board rows built from their runs: their view, and the rows by their latest run."""
        table = models.BoardRow.__table__
        found = session.execute(select(table.c.id, table.c.run_ids).where(table.c.id.in_(ids))).all()
        members: dict[int, list[int]] = {row_id: run_ids for row_id, run_ids in found}
        runs = sorted(r for i in ids for r in members.get(i, []))
        board = build_board(session, self.spec, self.sequence, self.track, keys=self.keys, run_ids=runs)
        page = view(board, self.extra, self.hardware_filter)
        return page, {row.entry.run_id: row for row in [*page.rows, *page.unofficial]}

    def _ranks(self, column: ranking.RankColumn, at: np.ndarray, ranked: np.ndarray) -> list[int | None]:
        """The ranks of the rows at these positions in one column (None: unranked, or no value)."""
        keys = _column_keys(self.snapshot.take(f"value:{column.key}", at), column.direction, column.precision)
        ranks = self._index(column).ranks(keys)
        return [int(r) if ok else None for r, ok in zip(ranks.tolist(), (ranked & np.isfinite(keys)).tolist())]

    # the page's sorts and filters (server.routers.pages.boards)

    def labels(self, name: str) -> tuple[np.ndarray, list[str]]:
        """What the page's filter `name` (g, f, structure, kind) reads: per row a code, and per code its label."""
        snapshot = self.snapshot
        column = {"g": "renderer", "f": "field", "structure": "structure", "kind": "kind"}[name]
        table = snapshot.tables[column]
        if name == "kind":
            labels = [str(v) for v in table]
        elif name == "structure":  # server.routers.pages.common.identity
            labels = ["–" if v is None or v == "-" else v for v in table]
        else:
            labels = [EXTERNAL if v is None else v for v in table]
        return snapshot.codes[column], labels

    def present(self, name: str, positions: np.ndarray) -> set[str]:
        """The labels of filter `name` among the rows at these positions."""
        codes, labels = self.labels(name)
        found = np.bincount(codes[positions], minlength=len(labels)) if len(labels) else np.zeros(0)
        return {labels[c] for c in np.flatnonzero(found).tolist()}

    def _chosen(self, name: str, value: str, positions: np.ndarray) -> np.ndarray:
        codes, labels = self.labels(name)
        wanted = [c for c, label in enumerate(labels) if label == value]
        return positions[np.isin(codes[positions], wanted)]

    def ordered(
        self, session: Session, sort: str | None, order: str, by_hardware: bool, chosen: dict[str, str]
    ) -> np.ndarray:
        """The official rows' positions as the page lists them (server.routers.pages.boards.sort_board)."""

        def make() -> np.ndarray:
            at = self.official_positions()
            for name, value in chosen.items():
                if value:
                    at = self._chosen(name, value, at)
            complete, incomplete = at[self.snapshot.complete[at]], at[~self.snapshot.complete[at]]
            if sort is None:
                if by_hardware:
                    table = self.snapshot.tables["hardware"]
                    rank = np.empty(len(table), dtype=np.int64)
                    rank[sorted(range(len(table)), key=lambda c: str(table[c]))] = np.arange(len(table))
                    complete = complete[np.lexsort((complete, rank[self.snapshot.codes["hardware"][complete]]))]
                return np.concatenate([complete, incomplete])
            if sort == "g":
                keyed: np.ndarray = complete
            elif sort == "f":
                codes, labels = self.labels("f")
                # each label's place in (the paper's F order, the label): one integer per code
                places = sorted(range(len(labels)), key=lambda c: (position(FIELD_ORDER, labels[c]), labels[c]))
                rank = np.empty(len(labels), dtype=np.int64)
                rank[places] = np.arange(len(labels))
                keyed = complete[np.lexsort((complete, rank[codes[complete]]))] if len(labels) else complete
            elif sort == "method":
                _, codes = np.unique(np.array(self._method_names(session, complete), dtype=str), return_inverse=True)
                codes = codes.reshape(-1)
                # Python's sorted(reverse=True) keeps equal names in the board's order
                return np.concatenate(
                    [complete[np.lexsort((complete, codes if order == "asc" else -codes))], incomplete]
                )
            else:
                values = self.snapshot.values[sort][complete]
                present = np.isfinite(values)
                p = complete[present]
                v = values[present] if order == "asc" else -values[present]
                return np.concatenate([p[np.lexsort((p, v))], complete[~present], incomplete])
            if order == "desc":  # g and f sort on keys that end with the row's place: no two are equal
                keyed = keyed[::-1]
            return np.concatenate([keyed, incomplete])

        return self.remember(("ordered", sort, order, by_hardware, tuple(chosen.items())), make)

    def _method_names(self, session: Session, positions: np.ndarray) -> list[str]:
        leads = self.snapshot.take("lead", positions).tolist()
        run, sub = models.Run.__table__, models.Submission.__table__
        found = session.execute(
            select(run.c.id, sub.c.method_name).join(sub, sub.c.id == run.c.submission_id).where(run.c.id.in_(leads))
        )
        names = {run_id: name for run_id, name in found}
        return [names[r].casefold() for r in leads]


def extra_columns(spec: ScenarioSpec, extra: Sequence[str]) -> list[Column]:
    return [*spec.columns, *(extra_column(k) for k in extra)]


def live_out(
    session: Session,
    live: LiveView,
    offset: int = 0,
    limit: int | None = None,
    *,
    unofficial: bool = False,
    published_rows: bool = True,
    missing_datasets: Sequence[str] = (),
) -> LeaderboardOut:
    """server.boards.view.board_out of a kept board: the rows offset .. offset + limit (all without a limit)."""
    positions = live.official_positions()
    shown = positions[offset : None if limit is None else offset + limit]
    rows = live.rows(session, shown)
    odd = live.rows(session, live.unofficial_positions()) if unofficial else []
    spec = live.spec
    return LeaderboardOut(
        scenario=spec.slug,
        sequence=live.sequence,
        track=live.track,
        tracks=list(spec.tracks),
        protocol=spec.protocol,
        available=not missing_datasets,
        missing_datasets=list(missing_datasets),
        columns=[column_out(c) for c in live.columns],
        rows=[row_out(page, r) for page, r in rows],
        total=live.total,
        offset=offset,
        limit=limit,
        unofficial=[row_out(page, r) for page, r in odd],
        unofficial_total=live.unofficial_total,
        published=[published.row_out(r, live.keys) for r in live.published] if published_rows else [],
        hardware=live.hardware,
        mixed_hardware=len(live.hardware) > 1 or MIXED in live.hardware,
    )
