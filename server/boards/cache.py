"""The one cache of kept boards (server.boards.live mirrors), their views and the bodies rendered from them (the
API and the pages read through it), keyed by the database's board epoch so several API processes agree. A new
epoch moves the rows that changed; no request rebuilds a board."""

from __future__ import annotations

import threading
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

from sqlalchemy import select
from sqlalchemy.orm import Session

from server import models
from server.boards.build import board_version
from server.boards.exports import FORMATS
from server.boards.live import LiveView, Mirror, extra_columns, live_out
from server.boards.view import PAGE_SIZE, keep
from server.scenarios import Manifest, ScenarioSpec

BoardFormat = Literal["json", "csv", "latex"]
ViewKey = tuple[tuple[str, ...], str | None]  # (extra columns, hardware)
KEPT = 32  # views and bodies kept per board epoch


@dataclass
class _Kept:
    """A board's mirror and, while its snapshot stays the same, the views and bodies asked of it."""

    mirror: Mirror
    views: dict[ViewKey, LiveView] = field(default_factory=dict)
    bodies: dict[tuple, str] = field(default_factory=dict)  # (view key, format, page, options) -> body


EPOCH = "boards: epoch"  # session.info: (the transaction it was read in, the board epoch)


def _epoch(session: Session) -> int:
    """The board epoch, read once per transaction: a page reads its board, its figures' and its hardware list
    as of one epoch."""
    found = session.info.get(EPOCH)
    if found is not None and found[0] is session.get_transaction():
        return found[1]
    version = board_version(session)  # begins the transaction where none had begun
    session.info[EPOCH] = (session.get_transaction(), version)
    return version


class BoardCache:
    """Per scenario, sequence and track, the board's mirror, caught up with the board epoch when it moves (a run
    finished, was rerun, cancelled or published): one request at a time makes the next snapshot, while the others
    go on reading the last one (a snapshot never changes)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._kept: dict[tuple[str, str | None, str], _Kept] = {}
        self.loads = 0  # mirrors read whole (tests: one cache for the API and the pages)

    def _current(self, session: Session, spec: ScenarioSpec, sequence: str | None, track: str) -> _Kept:
        version = _epoch(session)
        key = (spec.slug, sequence, track)
        with self._lock:
            kept = self._kept.setdefault(key, _Kept(Mirror(None)))
        mirror = kept.mirror
        if mirror.version >= version:  # a request whose epoch is older reads the newer snapshot
            return kept
        with mirror.lock:
            if mirror.version < version:  # not made by the request this one waited for
                board, scenario = models.Board.__table__, models.Scenario.__table__
                found = session.execute(
                    select(board.c.id, board.c.rebuilt)
                    .join(scenario, scenario.c.id == board.c.scenario_id)
                    .where(scenario.c.slug == spec.slug, board.c.sequence == (sequence or ""), board.c.track == track)
                ).first()
                board_id, rebuilt = (None, -1) if found is None else found
                if board_id != mirror.board_id or mirror.version < 0 or rebuilt > mirror.version:
                    mirror.board_id = board_id
                    mirror.load(session, version)
                    self.loads += 1
                else:
                    mirror.refresh(session, board_id, version)
                kept.views, kept.bodies = {}, {}
        return kept

    def follow(self, session: Session, manifest: Manifest) -> None:
        """Every board this process has read, moved to the epoch (server.boards.follow)."""
        with self._lock:
            keys = list(self._kept)
        for slug, sequence, track in keys:
            spec = manifest.get(slug)
            if spec is not None:
                self._current(session, spec, sequence, track)

    def _view(self, session: Session, kept: _Kept, spec, sequence, track, extra, hardware) -> LiveView:
        columns = extra_columns(spec, extra)
        mirror = kept.mirror
        keys = [c.metric.key for c in columns]
        if any(k not in mirror.snapshot.values for k in keys):
            with mirror.lock:
                mirror.need(session, keys)
                kept.views = {}
        snapshot = mirror.snapshot
        views = kept.views

        def make() -> LiveView:
            return LiveView(spec, sequence, track, columns, hardware, snapshot)

        view = keep(views, (tuple(extra), hardware), make, KEPT)
        return view if view.snapshot is snapshot else make()

    @contextmanager
    def reading(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None,
        track: str,
        extra: Sequence[str] = (),
        hardware: str | None = None,
    ) -> Iterator[LiveView]:
        """A view of the board as of now (its snapshot stays as it is while the caller reads it)."""
        kept = self._current(session, spec, sequence, track)
        yield self._view(session, kept, spec, sequence, track, extra, hardware)

    def rendered(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None,
        track: str,
        fmt: BoardFormat,
        extra: Sequence[str] = (),
        hardware: str | None = None,
        offset: int = 0,
        limit: int = PAGE_SIZE,
        *,
        unofficial: bool = False,
        published: bool = True,
        missing_datasets: Sequence[str] = (),
    ) -> str:
        """A view as JSON (rows offset .. offset + limit) or as a CSV / LaTeX export (every row)."""
        page = (offset, limit) if fmt == "json" else (0, None)
        options = (unofficial, published, tuple(missing_datasets))
        kept = self._current(session, spec, sequence, track)
        key = ((tuple(extra), hardware), fmt, page, options)  # emptied when the snapshot moves
        bodies = kept.bodies
        found = bodies.get(key)
        if found is not None:
            return found
        live = self._view(session, kept, spec, sequence, track, extra, hardware)
        body = live_out(
            session, live, *page, unofficial=unofficial, published_rows=published, missing_datasets=missing_datasets
        )
        return keep(bodies, key, lambda: FORMATS[fmt][1](body), KEPT)
