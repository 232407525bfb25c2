"""The boards as rows kept in the database (models.Board, BoardRow, BoardMember), changed in the transaction that
changes a run, so that reading a board never rebuilds it.

- A board row is what server.boards.view makes of a config's repeats (or of one run): `group_key` names it, its
  means per catalog metric are computed by the same code on the same runs in the same order (`board_rows`), so
  the kept rows equal a full rebuild's number for number (tests/service/test_board_state.py).
- Triggers of migration 0011 note each run whose rows may change (a run entering or leaving the current
  finished set, its results, its submission's visibility, its owner's name) in `board_dirty`; `keep_boards`
  makes a session factory drain those before every commit of a transaction that wrote to a table they watch
  (`update_runs`), so the change and its boards commit together. A change costs the rows of the runs that share
  its config, not the board's size.
- `rebuild_boards` is the full rebuild: migration 0011 and `nerfslam db rebuild-boards` (a repair) only.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from datetime import datetime, timedelta, UTC
from types import SimpleNamespace
from typing import Any, cast

from sqlalchemy import Table, delete, event, func, insert, select, text, update
from sqlalchemy.orm import ORMExecuteState, Session, SessionTransaction, sessionmaker

from engine.metrics.catalog import METRICS
from server import models
from server.boards.build import Board, Entry, _on_boards, build_board
from server.boards.view import _group_ids, _group_stats, row_order
from server.lifecycle import RANKED
from server.scenarios import ScenarioSpec, SequenceSpec

KEYS = tuple(METRICS)
EPOCH_CHANNEL = "board_epoch"  # PostgreSQL: notified by each transaction that advances the board epoch
CHUNK = 50_000  # runs a full rebuild reads at a time
_EPOCH = datetime(1970, 1, 1)


def _table(model: type[models.Base]) -> Table:
    return cast(Table, model.__table__)


def group_key(entry: Entry) -> str:
    """The row a run belongs to on a board (server.boards.view._group_ids): its config's repeats, or itself."""
    if entry.complete and entry.config_digest:
        repeat = [entry.config_digest, entry.hardware, entry.plugins, entry.submitter, entry.visibility]
        return "cfg:" + json.dumps(repeat)
    return f"run:{entry.run_id}"


def _encode(value: Any) -> bytes:
    """A part of row_order as bytes that sort as the part does (tuples element by element)."""
    if isinstance(value, tuple):
        return b"".join(_encode(v) for v in value)
    if isinstance(value, int):
        return (value + 2**62).to_bytes(8, "big")
    if isinstance(value, str):
        return value.encode() + b"\x00"  # a prefix sorts first, as in Python
    if isinstance(value, datetime):
        naive = value.astimezone(UTC).replace(tzinfo=None) if value.tzinfo else value
        return _encode((naive - _EPOCH) // timedelta(microseconds=1))
    raise TypeError(f"row_order holds a {type(value).__name__}, which the board's order key cannot encode")


def board_rows(board: Board) -> list[dict[str, Any]]:
    """The rows of a board read with every catalog metric (build_board(keys=KEYS)), as board_row values (without
    board, version or id): the groups, means and order of server.boards.view.view over the same entries."""
    entries = board.entries
    groups = _group_ids(entries)
    count = int(groups.max()) + 1 if len(entries) else 0
    members: list[list[Entry]] = [[] for _ in range(count)]
    for e, g in zip(entries, groups.tolist()):
        members[g].append(e)
    means = {k: _group_stats(board.means(k), groups, count)[0].tolist() for k in KEYS}
    out = []
    for g, runs in enumerate(members):
        lead = runs[-1]
        labels = lead.labels
        order = row_order(SimpleNamespace(entries=runs, entry=lead))  # type: ignore[arg-type]
        out.append(
            {
                "key": group_key(lead),
                "n": len(runs),
                "run_ids": [e.run_id for e in runs],
                "official": lead.official,
                "complete": lead.complete,
                "hardware": lead.hardware,
                "kind": lead.kind,
                "renderer": None if labels is None else labels.renderer,
                "field": None if labels is None else labels.field,
                "structure": None if labels is None else labels.structure,
                "order_key": _encode(order),
                **{k: None if math.isnan(means[k][g]) else means[k][g] for k in KEYS},
            }
        )
    return out


def scope(session: Session, scenario_id: int) -> ScenarioSpec:
    """What the board code reads of a scenario (its slug and sequences in order), from the database's mirror of
    the manifest: a session that changes runs holds no manifest."""
    scenario = session.get_one(models.Scenario, scenario_id)
    sequences = [SequenceSpec.model_construct(slug=q.slug) for q in scenario.sequences]  # type: ignore[call-arg]
    return ScenarioSpec.model_construct(slug=scenario.slug, sequences=sequences, columns=[])  # type: ignore[call-arg]


def _bump(session: Session) -> int:
    session.execute(update(models.BoardEpoch).where(models.BoardEpoch.id == 1).values(n=models.BoardEpoch.n + 1))
    if session.get_bind().dialect.name == "postgresql":  # API processes listen for it (server.boards.follow)
        session.execute(text(f"NOTIFY {EPOCH_CHANNEL}"))  # sent when this transaction commits
    return session.execute(select(models.BoardEpoch.n).where(models.BoardEpoch.id == 1)).scalar_one()


def _board_id(session: Session, scenario_id: int, sequence: str, track: str) -> int:
    board = _table(models.Board)
    where = (board.c.scenario_id == scenario_id, board.c.sequence == sequence, board.c.track == track)
    found = session.execute(select(board.c.id).where(*where)).scalar()
    if found is None:
        found = session.execute(
            insert(board)
            .values(scenario_id=scenario_id, sequence=sequence, track=track, rebuilt=0)
            .returning(board.c.id)
        ).scalar_one()
    return found


def _members(session: Session, spec: ScenarioSpec, scenario_id: int, track: str, key: str) -> list[int]:
    """The runs that may form the row `key`: the run itself, or the board's runs of that config by that
    submitter shown alike (board_rows keeps those of its hardware and plugin versions)."""
    if key.startswith("run:"):
        return [int(key[4:])]
    digest, _, _, submitter, visibility = json.loads(key[4:])
    run, sub = models.Run.__table__, models.Submission.__table__
    token, user = models.ApiToken.__table__, models.User.__table__
    query = (
        select(run.c.id)
        .select_from(
            run.join(sub, sub.c.id == run.c.submission_id)
            .join(token, token.c.id == sub.c.token_id)
            .join(user, user.c.id == token.c.user_id)
        )
        .where(
            sub.c.scenario_id == scenario_id,
            *_on_boards(run, sub, track),
            sub.c.config_sha256 == digest,
            sub.c.visibility == visibility,
            user.c.name == submitter,
        )
    )
    return list(session.execute(query).scalars())


def _write(session: Session, board_id: int, version: int, rows: dict[str, dict[str, Any] | None]) -> None:
    """Replace the rows `rows` names on a board (None: the row left it) and their members."""
    table, member = _table(models.BoardRow), _table(models.BoardMember)
    found: dict[str, int] = {
        key: row_id
        for key, row_id in session.execute(
            select(table.c.key, table.c.id).where(table.c.board_id == board_id, table.c.key.in_(list(rows)))
        )
    }
    if found:
        session.execute(delete(member).where(member.c.row_id.in_(list(found.values()))))
    gone = {k: None for k in KEYS}
    members = []
    for key, row in rows.items():
        values = {"n": 0, "run_ids": [], **gone} if row is None else row
        if key in found:
            session.execute(update(table).where(table.c.id == found[key]).values(version=version, **values))
            row_id = found[key]
        elif row is None:
            continue
        else:
            row_id = session.execute(
                insert(table).values(board_id=board_id, version=version, **values).returning(table.c.id)
            ).scalar_one()
        if row is not None:
            members += [{"run_id": r, "board_id": board_id, "row_id": row_id} for r in row["run_ids"]]
    if members:
        session.execute(insert(member), members)


def update_runs(session: Session, run_ids: Iterable[int]) -> None:
    """Bring the board rows of these runs up to date (a run finished, cancelled, rerun, published or deleted):
    the rows that held them and the rows they now belong to, recomputed from those rows' runs."""
    ids = sorted(set(run_ids))
    if not ids:
        return
    version = _bump(session)
    run, sub = models.Run.__table__, models.Submission.__table__
    boards: dict[tuple[int, str, str], set[int]] = {}  # (scenario, sequence or "", track) -> runs
    existing = session.execute(
        select(run.c.id, sub.c.scenario_id, sub.c.track)
        .select_from(run.join(sub, sub.c.id == run.c.submission_id))
        .where(run.c.id.in_(ids))
    ).all()
    scopes: dict[int, ScenarioSpec] = {}
    for run_id, scenario_id, track in existing:
        spec = scopes.get(scenario_id) or scopes.setdefault(scenario_id, scope(session, scenario_id))
        for sequence in ("", *(q.slug for q in spec.sequences)):
            boards.setdefault((scenario_id, sequence, track), set()).add(run_id)
    board, member = _table(models.Board), _table(models.BoardMember)
    held = session.execute(
        select(member.c.run_id, board.c.scenario_id, board.c.sequence, board.c.track)
        .select_from(member.join(board, board.c.id == member.c.board_id))
        .where(member.c.run_id.in_(ids))
    ).all()
    for run_id, scenario_id, sequence, track in held:
        boards.setdefault((scenario_id, sequence, track), set()).add(run_id)
    for (scenario_id, sequence, track), runs in sorted(boards.items()):
        spec = scopes.get(scenario_id) or scopes.setdefault(scenario_id, scope(session, scenario_id))
        board_id = _board_id(session, scenario_id, sequence, track)
        table = _table(models.BoardRow)
        keys = set(
            session.execute(
                select(table.c.key)
                .select_from(member.join(table, table.c.id == member.c.row_id))
                .where(member.c.board_id == board_id, member.c.run_id.in_(sorted(runs)))
            ).scalars()
        )
        now = build_board(session, spec, sequence or None, track, keys=(), run_ids=sorted(runs))
        keys |= {group_key(e) for e in now.entries}
        rows: dict[str, dict[str, Any] | None] = {}
        for key in sorted(keys):
            candidates = _members(session, spec, scenario_id, track, key)
            built = build_board(session, spec, sequence or None, track, keys=KEYS, run_ids=candidates)
            rows[key] = next((r for r in board_rows(built) if r["key"] == key), None)
        _write(session, board_id, version, rows)


WROTE = "boards: wrote"  # session.info: this transaction wrote to a table a board trigger watches
WATCHED = frozenset({"run", "sequence_result", "submission", "user_account"})  # migration 0011's triggers


def drain(session: Session) -> None:
    """Update the boards for the runs this transaction changed (the triggers' notes), before it commits. A
    transaction that wrote nothing has nothing noted: it commits without reading board_dirty."""
    session.flush()
    if not session.info.pop(WROTE, False):
        return
    dirty = _table(models.BoardDirty)
    noted = session.execute(select(dirty.c.id, dirty.c.run_id)).all()
    if noted:
        update_runs(session, [run_id for _, run_id in noted])
        session.execute(delete(dirty).where(dirty.c.id.in_([i for i, _ in noted])))


def _noted_insert(obj: models.Base) -> bool:
    """Whether inserting `obj` fires one of migration 0011's insert triggers: a run only when it enters a board
    (current and ranked; a submission's first run is queued), every sequence result; a new submission or user
    fires none (their triggers watch updates)."""
    if isinstance(obj, models.Run):
        return bool(obj.is_current) and obj.status in RANKED
    return isinstance(obj, models.SequenceResult)


def _flushed(session: Session, _context: Any) -> None:
    # after a flush, new, dirty and deleted still hold what it wrote; a submission's insert alone notes nothing,
    # so its commit skips reading board_dirty
    if any(_noted_insert(obj) for obj in session.new) or any(
        obj.__table__.name in WATCHED for obj in (*session.dirty, *session.deleted)
    ):
        session.info[WROTE] = True


def _executed(state: ORMExecuteState) -> None:
    if state.is_select:
        return
    table = getattr(state.statement, "table", None)  # an UPDATE, DELETE or INSERT names it; text() does not
    if table is None or getattr(table, "name", None) in WATCHED:
        state.session.info[WROTE] = True


def _ended(session: Session, transaction: SessionTransaction) -> None:
    if transaction.parent is None:  # committed or rolled back (not a savepoint inside it): the next starts clean
        session.info.pop(WROTE, None)


def keep_boards(factory: sessionmaker[Session]) -> sessionmaker[Session]:
    """Make every session of `factory` keep the boards in the transaction that changes them."""
    event.listen(factory, "after_flush", _flushed)
    event.listen(factory, "do_orm_execute", _executed)
    event.listen(factory, "after_transaction_end", _ended)
    event.listen(factory, "before_commit", drain)
    return factory


def rebuild_boards(session: Session, chunk: int = CHUNK) -> int:
    """Every board rebuilt from the runs stored (migration 0011 and `nerfslam db rebuild-boards`); returns the
    rows written. Runs are read `chunk` at a time; a config whose repeats span chunks is read again whole."""
    # the boards keep their ids and the rows get new ones, so an API process reads a rebuilt board whole
    first = (session.execute(select(func.max(models.BoardRow.id))).scalar() or 0) + 1
    for model in (models.BoardMember, models.BoardRow, models.BoardDirty):
        session.execute(delete(model))
    version = _bump(session)
    session.execute(update(models.Board).values(rebuilt=version))
    run, sub = models.Run.__table__, models.Submission.__table__
    last = session.execute(select(func.max(run.c.id))).scalar() or 0
    tracks = session.execute(select(sub.c.scenario_id, sub.c.track).distinct()).all()
    table, member = _table(models.BoardRow), _table(models.BoardMember)
    next_id = first
    written = 0
    for scenario_id, track in sorted(tracks):
        spec = scope(session, scenario_id)
        for sequence in ("", *(q.slug for q in spec.sequences)):
            board_id = _board_id(session, scenario_id, sequence, track)
            session.execute(update(models.Board).where(models.Board.id == board_id).values(rebuilt=version))
            rows: dict[str, dict[str, Any]] = {}
            spans: dict[str, int] = {}  # config row -> how many chunks held some of its runs
            for start in range(1, last + 1, chunk):
                built = build_board(session, spec, sequence or None, track, KEYS, range(start, start + chunk))
                for row in board_rows(built):
                    rows[row["key"]] = row
                    spans[row["key"]] = spans.get(row["key"], 0) + 1
            for key, seen in spans.items():
                if seen > 1:  # its repeats read whole
                    candidates = _members(session, spec, scenario_id, track, key)
                    built = build_board(session, spec, sequence or None, track, KEYS, candidates)
                    rows[key] = next(r for r in board_rows(built) if r["key"] == key)
            batch = []
            for row in rows.values():
                batch.append({"id": next_id, "board_id": board_id, "version": version, **row})
                next_id += 1
            for i in range(0, len(batch), 10_000):
                part = batch[i : i + 10_000]
                session.execute(insert(table), part)
                session.execute(
                    insert(member),
                    [{"run_id": r, "board_id": board_id, "row_id": row["id"]} for row in part for r in row["run_ids"]],
                )
            written += len(batch)
    if session.get_bind().dialect.name == "postgresql":  # the rows above named their ids
        session.execute(
            text("SELECT setval(pg_get_serial_sequence('board_row', 'id'), (SELECT max(id) FROM board_row))")
        )
    return written
