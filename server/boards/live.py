"""A kept board read by an API process (server/boards/state.py keeps its rows): the rows in the board's order
(the database's ordered index on the order key), their ranks and top-5 marks, and views of one page of rows.

Each process holds, per board, a `Mirror` of the rows' order, flags, labels and the means it was asked for, and per
ranked column a sorted array of the rounded means (`RankIndex`: a rank is a binary search). When the board epoch
moves, the mirror reads only the rows changed since (board_row.version) and moves them: the work of a change
does not grow with the board. A page's rows are built by server.boards.build and server.boards.view from their
own runs, so a page shows what the full board would, its ranks and marks from the indexes.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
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


_FLAGS = ("id", "order_key", "official", "complete", "hardware", "kind", "renderer", "field", "structure")


class Mirror:
    """The live rows of one board in its order, as of board epoch `version`."""

    def __init__(self, board_id: int | None) -> None:
        self.board_id = board_id
        self.version = -1
        self.ids = np.empty(0, dtype=np.int64)
        self.order = np.empty(0, dtype=object)  # order keys (bytes)
        self.official = np.empty(0, dtype=bool)
        self.complete = np.empty(0, dtype=bool)
        self.text: dict[str, np.ndarray] = {k: np.empty(0, dtype=object) for k in _FLAGS[4:]}
        self.values: dict[str, np.ndarray] = {}
        self.indexes: dict[tuple[str | None, str], RankIndex] = {}  # (hardware, column key)
        self.columns: dict[str, tuple[str, int]] = {}  # key -> (direction, precision) of the indexes
        self.derived: dict[Any, Any] = {}  # what views derive, cleared whenever the rows change
        self.lock = threading.RLock()  # a page reads its figures' view of the same board

    # reading from the database

    def _query(self, *columns):
        table = models.BoardRow.__table__
        return select(*(table.c[c] for c in columns)).where(table.c.board_id == self.board_id, table.c.n > 0)

    def load(self, session: Session, version: int) -> None:
        """Every live row, in the board's order (the ordered index)."""
        self.version = version
        self.indexes.clear()
        self.derived.clear()
        if self.board_id is None:
            return
        table = models.BoardRow.__table__
        found = session.execute(self._query(*_FLAGS, *self.values).order_by(table.c.order_key)).all()
        self._set(found, list(self.values))

    def _set(self, found: Sequence[Any], keys: Sequence[str]) -> None:
        columns = list(zip(*found)) if found else [() for _ in range(len(_FLAGS) + len(keys))]
        self.ids = np.array(columns[0], dtype=np.int64)
        self.order = np.empty(len(found), dtype=object)
        self.order[:] = [bytes(k) for k in columns[1]]
        self.official = np.array(columns[2], dtype=bool)
        self.complete = np.array(columns[3], dtype=bool)
        for i, name in enumerate(_FLAGS[4:], start=4):
            self.text[name] = np.empty(len(found), dtype=object)
            self.text[name][:] = list(columns[i])
        for i, key in enumerate(keys, start=len(_FLAGS)):
            self.values[key] = np.array([math.nan if v is None else v for v in columns[i]], dtype=np.float64)

    def need(self, session: Session, keys: Sequence[str]) -> None:
        """Read the means of `keys` not held yet."""
        missing = [k for k in keys if k not in self.values]
        if not missing or self.board_id is None:
            for k in missing:
                self.values[k] = np.full(len(self.ids), math.nan)
            return
        found = session.execute(self._query("id", *missing)).all()
        ids = np.array([r[0] for r in found], dtype=np.int64)
        where = np.argsort(ids)
        at = where[np.searchsorted(ids[where], self.ids)] if len(ids) else np.empty(0, dtype=np.int64)
        for i, key in enumerate(missing, start=1):
            column = np.array([math.nan if r[i] is None else r[i] for r in found], dtype=np.float64)
            self.values[key] = column[at] if len(at) else np.full(len(self.ids), math.nan)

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
            select(table.c.n, *(table.c[c] for c in (*_FLAGS, *keys))).where(
                table.c.board_id == self.board_id, table.c.version > self.version
            )
        ).all()
        if len(changed) > BULK:
            self.load(session, version)
            return
        if changed:
            self._move(changed, keys)
            self.derived.clear()
        self.version = version

    def _move(self, changed: Sequence[Any], keys: Sequence[str]) -> None:
        ids = np.array([r[1] for r in changed], dtype=np.int64)
        gone = np.flatnonzero(np.isin(self.ids, ids))
        for (hardware, key), index in self.indexes.items():  # the old rows leave the indexes
            direction, precision = self.columns[key]
            for at in gone.tolist():
                if self._indexed(at, hardware):
                    index.remove(
                        float(_column_keys(self.values[key][at : at + 1], direction, precision)[0]), int(self.ids[at])
                    )
        self.ids, self.order = np.delete(self.ids, gone), np.delete(self.order, gone)
        self.official, self.complete = np.delete(self.official, gone), np.delete(self.complete, gone)
        for name in self.text:
            self.text[name] = np.delete(self.text[name], gone)
        for key in self.values:
            self.values[key] = np.delete(self.values[key], gone)
        for row in sorted((r for r in changed if r[0] > 0), key=lambda r: bytes(r[2])):
            order_key = bytes(row[2])
            at = int(np.searchsorted(self.order, order_key)) if len(self.order) else 0
            self.ids = np.insert(self.ids, at, row[1])
            self.order = np.insert(self.order, at, None)
            self.order[at] = order_key
            self.official = np.insert(self.official, at, row[3])
            self.complete = np.insert(self.complete, at, row[4])
            for i, name in enumerate(_FLAGS[4:], start=5):
                self.text[name] = np.insert(self.text[name], at, None)
                self.text[name][at] = row[i]
            for i, key in enumerate(keys, start=len(_FLAGS) + 1):
                self.values[key] = np.insert(self.values[key], at, math.nan if row[i] is None else row[i])
            for (hardware, key), index in self.indexes.items():
                if self._indexed(at, hardware):
                    direction, precision = self.columns[key]
                    index.add(float(_column_keys(self.values[key][at : at + 1], direction, precision)[0]), int(row[1]))

    def _indexed(self, at: int, hardware: str | None) -> bool:
        return bool(
            self.official[at] and self.complete[at] and (hardware is None or self.text["hardware"][at] == hardware)
        )

    # what views read

    def shown(self, hardware: str | None) -> np.ndarray:
        """A mask of the rows a view over `hardware` (None: every machine) holds."""
        if hardware is None:
            return np.ones(len(self.ids), dtype=bool)
        return self.text["hardware"] == hardware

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


def lead_run(order_key: bytes) -> int:
    """The run a row is named by: the last part of its order key (server.boards.state._encode)."""
    return int.from_bytes(order_key[-8:], "big") - 2**62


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
        return self.remember("hardware", lambda: sorted(set(self.mirror.text["hardware"][self._mask()].tolist())))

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
            ranks = np.zeros((len(placed), len(layout)), dtype=np.int64)
            for j, c in enumerate(layout):
                keys = _column_keys(self.mirror.values[c.key][at], c.direction, c.precision)
                index = self._index(c)
                ranks[:, j] = [index.rank(k) or 0 for k in keys.tolist()]
            tops = ranking.top_marks_array(ranks, [c.marked_ranks for c in layout])
            return {i: int(t) for i, t in zip(placed, tops.tolist()) if t}

        return self.remember("top", make)

    def rows(self, session: Session, positions: Sequence[int]) -> tuple[View, list[RankedRow]]:
        """The rows at these positions of the board's order, built from their runs, with the board's ranks and
        marks; and the view they belong to (row_out reads it)."""
        ids = self.mirror.ids[np.asarray(positions, dtype=np.int64)].tolist() if len(positions) else []
        table = models.BoardRow.__table__
        found = session.execute(select(table.c.id, table.c.run_ids).where(table.c.id.in_(ids))) if ids else []
        members = {row_id: run_ids for row_id, run_ids in found}
        runs = sorted(r for i in ids for r in members.get(i, []))
        board = build_board(session, self.spec, self.sequence, self.track, keys=self.keys, run_ids=runs)
        page = view(board, self.extra, self.hardware_filter)
        by_lead = {row.entry.run_id: row for row in [*page.rows, *page.unofficial]}
        tops = self.top_marks()
        out = []
        for row_id, at in zip(ids, np.asarray(positions).tolist()):
            row = by_lead[lead_run(self.mirror.order[at])]
            if self.mirror.official[at] and self.mirror.complete[at]:
                row.ranks = {c.key: self._index(c).rank(_key(row.values[c.key], c)) for c in self.rank_columns}
            else:
                row.ranks = {c.key: None for c in self.rank_columns}
            row.top_mark = tops.get(row_id)
            out.append(row)
        return page, out

    # the page's sorts and filters (server.routers.pages.boards)

    def labels(self, name: str) -> np.ndarray:
        """Per row, the value the page's filter `name` (g, f, structure, kind) reads."""

        def make() -> np.ndarray:
            mirror = self.mirror
            if name == "kind":
                return mirror.text["kind"]
            column = {"g": "renderer", "f": "field", "structure": "structure"}[name]
            external = mirror.text["renderer"] == None  # noqa: E711 (an object array's elementwise test)
            shown = np.where(external, EXTERNAL if name != "structure" else "–", mirror.text[column])
            if name == "structure":
                shown = np.where(shown == "-", "–", shown)
            return shown

        return self.remember(("labels", name), make)

    def ordered(
        self, session: Session, sort: str | None, order: str, by_hardware: bool, chosen: dict[str, str]
    ) -> np.ndarray:
        """The official rows' positions as the page lists them (server.routers.pages.boards.sort_board)."""

        def make() -> np.ndarray:
            at = self.official_positions()
            for name, value in chosen.items():
                if value:
                    at = at[self.labels(name)[at] == value]
            complete, incomplete = at[self.mirror.complete[at]], at[~self.mirror.complete[at]]
            if sort is None:
                if by_hardware:
                    complete = complete[np.lexsort((complete, self.mirror.text["hardware"][complete].astype(str)))]
                return np.concatenate([complete, incomplete])
            if sort == "g":
                keyed: np.ndarray = complete
            elif sort == "f":
                f = self.labels("f")[complete]
                keyed = complete[
                    np.lexsort((complete, f.astype(str), np.array([position(FIELD_ORDER, v) for v in f.tolist()])))
                ]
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
        leads = [lead_run(k) for k in self.mirror.order[positions].tolist()]
        run, sub = models.Run.__table__, models.Submission.__table__
        found = session.execute(
            select(run.c.id, sub.c.method_name).join(sub, sub.c.id == run.c.submission_id).where(run.c.id.in_(leads))
        )
        names = {run_id: name for run_id, name in found}
        return [names[r].casefold() for r in leads]


def _key(value: float | None, column: ranking.RankColumn) -> float:
    if value is None:
        return math.nan
    return float(_column_keys(np.array([value]), column.direction, column.precision)[0])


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
