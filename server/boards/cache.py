"""The one cache of built boards, their views and the bodies rendered from them (the API and the pages read
through it), keyed by the database's board epoch so several API processes agree."""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from sqlalchemy.orm import Session

from server.boards.build import Board, board_version, build_board
from server.boards.exports import FORMATS
from server.boards.view import PAGE_SIZE, View, board_out, keep, view
from server.scenarios import ScenarioSpec

BoardFormat = Literal["json", "csv", "latex"]
ViewKey = tuple[tuple[str, ...], str | None]  # (extra columns, hardware)
# how many views and bodies a build keeps (each of those may hold a list of every row: a few hundred kB at
# 10,000 runs)
KEPT = 32


@dataclass
class _Built:
    """A built board while `board_version` stays the same, with the views and bodies asked of it."""

    version: int
    board: Board
    views: dict[ViewKey, View] = field(default_factory=dict)
    bodies: dict[tuple, str] = field(default_factory=dict)  # (view key, format, page, options) -> body


class BoardCache:
    """Built boards (per scenario, sequence and track), rebuilt when `board_version` changes (a run finished, was
    rerun, or changed visibility). The views and bodies of one build are bounded (KEPT each); a board is built
    by one request at a time, the others wait for it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._entries: dict[tuple[str, str | None, str], _Built] = {}
        self._building: dict[tuple[str, str | None, str], threading.Lock] = {}

    def _built(self, session: Session, spec: ScenarioSpec, sequence: str | None, track: str) -> _Built:
        version = board_version(session)
        key = (spec.slug, sequence, track)
        with self._lock:
            entry = self._entries.get(key)
            building = self._building.setdefault(key, threading.Lock())
        if entry is not None and entry.version == version:
            return entry
        with building:
            with self._lock:
                entry = self._entries.get(key)
            if entry is None or entry.version != version:
                entry = _Built(version, build_board(session, spec, sequence, track))
                with self._lock:
                    self._entries[key] = entry
        return entry

    def view(
        self,
        session: Session,
        spec: ScenarioSpec,
        sequence: str | None,
        track: str,
        extra: Sequence[str] = (),
        hardware: str | None = None,
    ) -> View:
        built = self._built(session, spec, sequence, track)
        built.board.load(session, extra)
        return keep(built.views, (tuple(extra), hardware), lambda: view(built.board, extra, hardware), KEPT)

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
        built = self._built(session, spec, sequence, track)
        built.board.load(session, extra)
        views_key = (tuple(extra), hardware)
        page = (offset, limit) if fmt == "json" else (0, None)
        options = (unofficial, published, tuple(missing_datasets))

        def render() -> str:
            ranked = keep(built.views, views_key, lambda: view(built.board, extra, hardware), KEPT)
            body = board_out(
                ranked, *page, unofficial=unofficial, published_rows=published, missing_datasets=missing_datasets
            )
            return FORMATS[fmt][1](body)

        return keep(built.bodies, (views_key, fmt, page, options), render, KEPT)
