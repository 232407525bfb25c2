"""A kept board read by an API process (server/boards/state.py keeps its rows): the rows in the board's order
(the database's ordered index on the order key), their ranks and top-5 marks, and views of one page of rows.

Each process holds, per board, a `Mirror` of the rows' order, flags, labels and the means it was asked for, and per
ranked column a sorted array of the rounded means (`RankIndex`: a rank is a binary search). When the board epoch
moves, the mirror reads only the rows changed since (board_row.version) and moves them: the work of a change
does not grow with the board. A page's rows are built by server.boards.build and server.boards.view from their
own runs, so a page shows what the full board would, its ranks and marks from the indexes.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from engine.labels import FIELD_ORDER, position
from server import models, ranking
from server.boards import published
from server.boards.build import MIXED, build_board
from server.boards.view import EXTRA_GROUP, RankedRow, View, column_out, extra_column, rank_columns, row_out, view
from server.scenarios import Column, ScenarioSpec
from server.schemas import LeaderboardOut

EXTERNAL = "External"  # server.routers.pages.common.EXTERNAL: an external result's G and F
BULK = 2_000  # changed rows past which a mirror is read again whole
MEMO = 64  # derived things a mirror keeps across epochs


def _column_keys(values: np.ndarray, direction: str, precision: int) -> np.ndarray:
    """The values as server.ranking.rank_array compares them: lower is better, after display rounding."""
    sign = 1.0 if direction == "lower" else -1.0
    return sign * ranking.display_round(np.asarray(values, dtype=np.float64), precision)


@dataclass
class RankIndex:
    """The ranked rows (official and complete) of one column, by their rounded mean: keys ascending, better first."""

    keys: np.ndarray
    ids: np.ndarray

    def rank(self, key: float) -> int | None:
        if math.isnan(key):
            return None
        return 1 + int(np.searchsorted(self.keys, key, side="left"))

    def placed(self, marked: int) -> np.ndarray:
        """The ids of the rows whose rank is at most `marked`."""
        if len(self.keys) <= marked:
            return self.ids
        return self.ids[: int(np.searchsorted(self.keys, self.keys[marked - 1], side="right"))]

    def remove(self, key: float, row_id: int) -> None:
        lo, hi = np.searchsorted(self.keys, key, side="left"), np.searchsorted(self.keys, key, side="right")
        at = lo + np.flatnonzero(self.ids[lo:hi] == row_id)
        if len(at):
            self.keys, self.ids = np.delete(self.keys, at[0]), np.delete(self.ids, at[0])

    def add(self, key: float, row_id: int) -> None:
        at = int(np.searchsorted(self.keys, key, side="right"))
        self.keys, self.ids = np.insert(self.keys, at, key), np.insert(self.ids, at, row_id)


_FLAGS = ("id", "order_key", "official", "complete", "version")
TEXT = ("hardware", "kind", "renderer", "field", "structure")  # kept as codes into a table per mirror


def _split(order_key: bytes) -> tuple[bytes, int, int]:
    """An order key (server.boards.state._encode of row_order) as its prefix (failures and labels: few distinct
    ones on a board), its first run's time and its lead run; compared in that order, as the whole key is."""
    key = bytes(order_key)
    return key[:-16], int.from_bytes(key[-16:-8], "big"), int.from_bytes(key[-8:], "big") - 2**62


class Mirror:
    """The live rows of one board in its order, as of board epoch `version`: per row its id, order (prefix code,
    first run's time, lead run), flags, label codes and the means asked for, each an array."""

    def __init__(self, board_id: int | None) -> None:
        self.board_id = board_id
        self.version = -1
        self.prefixes: list[bytes] = []  # sorted: a row's prefix code is its index here
        self.tables: dict[str, list[str | None]] = {name: [] for name in TEXT}
        self.lookup: dict[str, dict[str | None, int]] = {name: {} for name in TEXT}
        self._clear()
        self.values: dict[str, np.ndarray] = {}
        self.indexes: dict[tuple[str | None, str], RankIndex] = {}  # (hardware, column key)
        self.columns: dict[str, tuple[str, int]] = {}  # key -> (direction, precision) of the indexes
        self.lock = threading.RLock()  # a page reads its figures' view of the same board
        self._memo: dict[Any, Any] = {}  # what is derived from some rows' content (keyed by their versions)

    def memo(self, key: Any, make: Callable[[], Any]) -> Any:
        """make(), kept while its key (which names the rows it read and their versions) is among the last MEMO."""
        found = self._memo.pop(key, None)
        if found is None:
            found = make()
        self._memo[key] = found
        while len(self._memo) > MEMO:
            self._memo.pop(next(iter(self._memo)))
        return found

    def _clear(self) -> None:
        self.ids = np.empty(0, dtype=np.int64)
        self.prefix = np.empty(0, dtype=np.int32)
        self.created = np.empty(0, dtype=np.int64)
        self.lead = np.empty(0, dtype=np.int64)
        self.official = np.empty(0, dtype=bool)
        self.complete = np.empty(0, dtype=bool)
        self.row_version = np.empty(0, dtype=np.int64)
        self.codes: dict[str, np.ndarray] = {name: np.empty(0, dtype=np.int32) for name in TEXT}

    def code(self, name: str, value: str | None) -> int:
        found = self.lookup[name].get(value)
        if found is None:
            found = self.lookup[name][value] = len(self.tables[name])
            self.tables[name].append(value)
        return found

    def _prefix_code(self, prefix: bytes) -> None:
        """Add a prefix in its place (the codes after it move up one) when new."""
        at = bisect.bisect_left(self.prefixes, prefix)
        if at == len(self.prefixes) or self.prefixes[at] != prefix:
            self.prefixes.insert(at, prefix)
            self.prefix[self.prefix >= at] += 1

    # reading from the database

    def _query(self, *columns):
        table = models.BoardRow.__table__
        return select(*(table.c[c] for c in columns)).where(table.c.board_id == self.board_id, table.c.n > 0)

    def load(self, session: Session, version: int) -> None:
        """Every live row, in the board's order (the ordered index on the order key)."""
        self.version = version
        self.indexes.clear()
        self.prefixes = []
        self._clear()
        keys = list(self.values)
        self.values = {}
        if self.board_id is None:
            self.values = {k: np.empty(0) for k in keys}
            return
        table = models.BoardRow.__table__
        found = session.execute(self._query(*_FLAGS, *TEXT, *keys).order_by(table.c.order_key)).all()
        n = len(found)
        split = [_split(row[1]) for row in found]
        self.prefixes = sorted({p for p, _, _ in split})
        codes = {p: i for i, p in enumerate(self.prefixes)}
        self.ids = np.fromiter((row[0] for row in found), dtype=np.int64, count=n)
        self.prefix = np.fromiter((codes[p] for p, _, _ in split), dtype=np.int32, count=n)
        self.created = np.fromiter((c for _, c, _ in split), dtype=np.int64, count=n)
        self.lead = np.fromiter((lead for _, _, lead in split), dtype=np.int64, count=n)
        self.official = np.fromiter((row[2] for row in found), dtype=bool, count=n)
        self.complete = np.fromiter((row[3] for row in found), dtype=bool, count=n)
        self.row_version = np.fromiter((row[4] for row in found), dtype=np.int64, count=n)
        for i, name in enumerate(TEXT, start=len(_FLAGS)):
            self.codes[name] = np.fromiter((self.code(name, row[i]) for row in found), dtype=np.int32, count=n)
        for i, key in enumerate(keys, start=len(_FLAGS) + len(TEXT)):
            self.values[key] = np.fromiter((math.nan if r[i] is None else r[i] for r in found), np.float64, count=n)

    def need(self, session: Session, keys: Sequence[str]) -> None:
        """Read the means of `keys` not held yet."""
        missing = [k for k in keys if k not in self.values]
        if not missing:
            return
        if self.board_id is None or not len(self.ids):
            for k in missing:
                self.values[k] = np.full(len(self.ids), math.nan)
            return
        found = session.execute(self._query("id", *missing)).all()
        ids = np.fromiter((r[0] for r in found), dtype=np.int64, count=len(found))
        where = np.argsort(ids)
        at = where[np.searchsorted(ids[where], self.ids)]
        for i, key in enumerate(missing, start=1):
            column = np.fromiter((math.nan if r[i] is None else r[i] for r in found), np.float64, count=len(found))
            self.values[key] = column[at]

    def refresh(self, session: Session, board_id: int | None, version: int) -> None:
        """Catch up with board epoch `version`: the rows changed since, moved into place."""
        if board_id != self.board_id or self.version < 0:
            self.board_id = board_id
            self.load(session, version)
            return
        if self.board_id is None:
            self.version = version
            return
        table = models.BoardRow.__table__
        keys = list(self.values)
        changed = session.execute(
            select(table.c.n, *(table.c[c] for c in (*_FLAGS, *TEXT, *keys))).where(
                table.c.board_id == self.board_id, table.c.version > self.version
            )
        ).all()
        if len(changed) > BULK:
            self.load(session, version)
            return
        if changed:
            self._move(changed, keys)
        self.version = version

    def _move(self, changed: Sequence[Any], keys: Sequence[str]) -> None:
        """Take the changed rows out (of the arrays and the rank indexes) and put the live ones in their place."""
        gone = np.flatnonzero(np.isin(self.ids, np.array([r[1] for r in changed], dtype=np.int64)))
        for (hardware, key), index in self.indexes.items():
            direction, precision = self.columns[key]
            for at in gone.tolist():
                if self._indexed(at, hardware):
                    index.remove(_key(self.values[key][at], direction, precision), int(self.ids[at]))
        if len(gone):  # each np.delete copies its array: a run that only joins the board deletes nothing
            for name in ("ids", "prefix", "created", "lead", "official", "complete", "row_version"):
                setattr(self, name, np.delete(getattr(self, name), gone))
            for name in TEXT:
                self.codes[name] = np.delete(self.codes[name], gone)
            for key in keys:
                self.values[key] = np.delete(self.values[key], gone)
        live = [r for r in changed if r[0] > 0]
        if not live:
            return
        split = [_split(r[2]) for r in live]
        for prefix, _, _ in split:
            self._prefix_code(prefix)  # may move the codes of the rows kept
        codes = {p: i for i, p in enumerate(self.prefixes)}
        new = sorted(((codes[p], c, lead, i) for i, (p, c, lead) in enumerate(split)))
        places = []
        for code, created, lead, _ in new:
            lo, hi = np.searchsorted(self.prefix, code, "left"), np.searchsorted(self.prefix, code, "right")
            first = int(lo + np.searchsorted(self.created[lo:hi], created, "left"))
            last = int(lo + np.searchsorted(self.created[lo:hi], created, "right"))
            places.append(first + int(np.searchsorted(self.lead[first:last], lead)))
        rows = [live[i] for *_, i in new]
        self.ids = np.insert(self.ids, places, [r[1] for r in rows])
        self.prefix = np.insert(self.prefix, places, [p for p, *_ in new])
        self.created = np.insert(self.created, places, [c for _, c, *_ in new])
        self.lead = np.insert(self.lead, places, [lead for _, _, lead, _ in new])
        self.official = np.insert(self.official, places, [r[3] for r in rows])
        self.complete = np.insert(self.complete, places, [r[4] for r in rows])
        self.row_version = np.insert(self.row_version, places, [r[5] for r in rows])
        for i, name in enumerate(TEXT, start=len(_FLAGS) + 1):
            self.codes[name] = np.insert(self.codes[name], places, [self.code(name, r[i]) for r in rows])
        for i, key in enumerate(keys, start=len(_FLAGS) + len(TEXT) + 1):
            self.values[key] = np.insert(self.values[key], places, [math.nan if r[i] is None else r[i] for r in rows])
        # np.insert puts each new row before the row at its place in the old arrays, so the k-th stands k later
        now = np.asarray(places) + np.arange(len(places))
        for (hardware, key), index in self.indexes.items():
            direction, precision = self.columns[key]
            for at in now.tolist():
                if self._indexed(at, hardware):
                    index.add(_key(self.values[key][at], direction, precision), int(self.ids[at]))

    def _indexed(self, at: int, hardware: str | None) -> bool:
        if not (self.official[at] and self.complete[at]):
            return False
        return hardware is None or self.tables["hardware"][self.codes["hardware"][at]] == hardware

    # what views read

    def shown(self, hardware: str | None) -> np.ndarray:
        """A mask of the rows a view over `hardware` (None: every machine) holds."""
        if hardware is None:
            return np.ones(len(self.ids), dtype=bool)
        return self.codes["hardware"] == self.lookup["hardware"].get(hardware, -1)

    def text(self, name: str, positions: np.ndarray) -> list[str | None]:
        table = self.tables[name]
        return [table[c] for c in self.codes[name][positions].tolist()]

    def index(self, hardware: str | None, key: str, direction: str, precision: int) -> RankIndex:
        found = self.indexes.get((hardware, key))
        if found is None:
            ranked = self.official & self.complete & self.shown(hardware)
            keys = _column_keys(self.values[key][ranked], direction, precision)
            ids = self.ids[ranked]
            finite = np.isfinite(keys)
            keys, ids = keys[finite], ids[finite]
            order = np.argsort(keys, kind="stable")
            found = RankIndex(keys[order], ids[order])
            self.indexes[(hardware, key)] = found
            self.columns[key] = (direction, precision)
        return found

    def positions(self, ids: Sequence[int]) -> np.ndarray:
        """Where the rows of `ids` stand in the board's order."""
        wanted = np.asarray(ids, dtype=np.int64)
        at = np.flatnonzero(np.isin(self.ids, wanted))
        by_id = dict(zip(self.ids[at].tolist(), at.tolist()))
        return np.array([by_id[i] for i in wanted.tolist()], dtype=np.int64)


def _key(value: float | None, direction: str, precision: int) -> float:
    """One mean as _column_keys compares it (NaN: none)."""
    if value is None or math.isnan(value):
        return math.nan
    return float(_column_keys(np.array([value]), direction, precision)[0])


@dataclass
class LiveView:
    """One board's view (columns, hardware) over a mirror: the rows in order, their ranks, and the rows of any
    set of them built as server.boards.view builds them."""

    spec: ScenarioSpec
    sequence: str | None
    track: str
    columns: list[Column]
    hardware_filter: str | None
    mirror: Mirror
    version: int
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
        return self.mirror.shown(self.hardware_filter)

    def official_positions(self) -> np.ndarray:
        return self.remember("official", lambda: np.flatnonzero(self._mask() & self.mirror.official))

    def unofficial_positions(self) -> np.ndarray:
        return self.remember("unofficial", lambda: np.flatnonzero(self._mask() & ~self.mirror.official))

    @property
    def total(self) -> int:
        return len(self.official_positions())

    @property
    def unofficial_total(self) -> int:
        return len(self.unofficial_positions())

    @property
    def hardware(self) -> list[str]:
        def make() -> list[str]:
            table = self.mirror.tables["hardware"]
            present = np.bincount(self.mirror.codes["hardware"][self._mask()], minlength=len(table))
            return sorted(str(table[c]) for c in np.flatnonzero(present).tolist())

        return self.remember("hardware", make)

    @property
    def published(self) -> list[published.PublishedRow]:
        return published.rows_for(self.spec.slug, self.sequence, self.track)

    @property
    def rank_columns(self) -> list[ranking.RankColumn]:
        return rank_columns(self.columns)

    def _index(self, column: ranking.RankColumn) -> RankIndex:
        return self.mirror.index(self.hardware_filter, column.key, column.direction, column.precision)

    def top_marks(self) -> dict[int, int]:
        """Row id -> its top-5 mark (ranking.top_marks_array over the layout's columns): only a row placed in
        some column can hold one, and every such row is among those the indexes place first."""

        def make() -> dict[int, int]:
            layout = [c for c, col in zip(self.rank_columns, self.columns) if col.group != EXTRA_GROUP]
            placed = sorted({int(i) for c in layout for i in self._index(c).placed(c.marked_ranks).tolist()})
            if not placed:
                return {}
            at = self.mirror.positions(placed)
            ranked = np.ones(len(at), dtype=bool)
            ranks = np.zeros((len(placed), len(layout)), dtype=np.int64)
            for j, c in enumerate(layout):
                ranks[:, j] = [r or 0 for r in self._ranks(c, at, ranked)]
            tops = ranking.top_marks_array(ranks, [c.marked_ranks for c in layout])
            return {i: int(t) for i, t in zip(placed, tops.tolist()) if t}

        return self.remember("top", make)

    def rows(self, session: Session, positions: Sequence[int] | np.ndarray) -> tuple[View, list[RankedRow]]:
        """The rows at these positions of the board's order, built from their runs, with the board's ranks and
        marks; and the view they belong to (row_out reads it)."""
        mirror = self.mirror
        at = np.asarray(positions, dtype=np.int64)
        ids = mirror.ids[at].tolist()
        # the rows as built from their runs stay right while the rows do (their ids and versions): only ranks move
        memo = ("rows", tuple(ids), tuple(mirror.row_version[at].tolist()), tuple(self.keys), self.hardware_filter)

        def build() -> tuple[View, dict[int, RankedRow]]:
            table = models.BoardRow.__table__
            found = session.execute(select(table.c.id, table.c.run_ids).where(table.c.id.in_(ids))).all() if ids else []
            members: dict[int, list[int]] = {row_id: run_ids for row_id, run_ids in found}
            runs = sorted(r for i in ids for r in members.get(i, []))
            board = build_board(session, self.spec, self.sequence, self.track, keys=self.keys, run_ids=runs)
            page = view(board, self.extra, self.hardware_filter)
            return page, {row.entry.run_id: row for row in [*page.rows, *page.unofficial]}

        page, by_lead = mirror.memo(memo, build)
        ranked = mirror.official[at] & mirror.complete[at]
        columns = {c.key: self._ranks(c, at, ranked) for c in self.rank_columns}
        tops = self.top_marks()
        out = []
        for k, (row_id, lead) in enumerate(zip(ids, mirror.lead[at].tolist())):
            row = by_lead[lead]
            row.ranks = {key: ranks[k] for key, ranks in columns.items()}
            row.top_mark = tops.get(row_id)
            out.append(row)
        return page, out

    def _ranks(self, column: ranking.RankColumn, at: np.ndarray, ranked: np.ndarray) -> list[int | None]:
        """The ranks of the rows at these positions in one column (None: unranked, or no value)."""
        keys = _column_keys(self.mirror.values[column.key][at], column.direction, column.precision)
        ranks = 1 + np.searchsorted(self._index(column).keys, keys, side="left")
        return [int(r) if ok else None for r, ok in zip(ranks.tolist(), (ranked & np.isfinite(keys)).tolist())]

    # the page's sorts and filters (server.routers.pages.boards)

    def labels(self, name: str) -> tuple[np.ndarray, list[str]]:
        """What the page's filter `name` (g, f, structure, kind) reads: per row a code, and per code its label."""
        mirror = self.mirror
        column = {"g": "renderer", "f": "field", "structure": "structure", "kind": "kind"}[name]
        table = mirror.tables[column]
        if name == "kind":
            labels = [str(v) for v in table]
        elif name == "structure":  # server.routers.pages.common.identity
            labels = ["–" if v is None or v == "-" else v for v in table]
        else:
            labels = [EXTERNAL if v is None else v for v in table]
        return mirror.codes[column], labels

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
            complete, incomplete = at[self.mirror.complete[at]], at[~self.mirror.complete[at]]
            if sort is None:
                if by_hardware:
                    table = self.mirror.tables["hardware"]
                    rank = np.empty(len(table), dtype=np.int64)
                    rank[sorted(range(len(table)), key=lambda c: str(table[c]))] = np.arange(len(table))
                    complete = complete[np.lexsort((complete, rank[self.mirror.codes["hardware"][complete]]))]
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
                values = self.mirror.values[sort][complete]
                present = np.isfinite(values)
                p = complete[present]
                v = values[present] if order == "asc" else -values[present]
                return np.concatenate([p[np.lexsort((p, v))], complete[~present], incomplete])
            if order == "desc":  # g and f sort on keys that end with the row's place: no two are equal
                keyed = keyed[::-1]
            return np.concatenate([keyed, incomplete])

        return self.remember(("ordered", sort, order, by_hardware, tuple(chosen.items())), make)

    def _method_names(self, session: Session, positions: np.ndarray) -> list[str]:
        leads = self.mirror.lead[positions].tolist()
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
    page, rows = live.rows(session, shown)
    odd_page, odd = live.rows(session, live.unofficial_positions()) if unofficial else (page, [])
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
        rows=[row_out(page, r) for r in rows],
        total=live.total,
        offset=offset,
        limit=limit,
        unofficial=[row_out(odd_page, r) for r in odd],
        unofficial_total=live.unofficial_total,
        published=[published.row_out(r, live.keys) for r in live.published] if published_rows else [],
        hardware=live.hardware,
        mixed_hardware=len(live.hardware) > 1 or MIXED in live.hardware,
    )
