"""Boards kept incrementally (server/boards/state.py) equal boards rebuilt from scratch, and show what the full
build showed (server.boards.build + view), for random sequences of finish, cancel, rerun, publish and delete, on
SQLite and PostgreSQL."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from sqlalchemy import select, text

from engine.results import SequenceStatus, SequenceSummary
from server import datasets, lifecycle, models
from server.boards import blocks
from server.boards.build import build_board
from server.boards.state import rebuild_boards
from server.boards.view import board_out, view
from server.db import session_scope, utcnow
from tests.service.test_boards import LAPTOP, SERVER, seed_run
from tests.support.service import Api


@pytest.fixture(autouse=True)
def small_blocks(monkeypatch):
    """Blocks of two rows (server/boards/blocks.py): the boards here span many, and changes split them."""
    monkeypatch.setattr(blocks, "BLOCK", 2)


CONFIGS = ({"field": {"type": "dense"}}, {"field": {"type": "hash_grid"}}, {"field": {"type": "tri_plane"}})
VALUES = (1.0, 1.25, 2.0)  # few, so rows tie on their rounded means


def snapshot(session) -> dict:
    """Every live board row and every membership, by board and row key (ids and versions aside)."""
    board, row, member = models.Board.__table__, models.BoardRow.__table__, models.BoardMember.__table__
    skip = {"id", "board_id", "version"}
    rows = {}
    for found in session.execute(
        select(board.c.scenario_id, board.c.sequence, board.c.track, row).join(board, board.c.id == row.c.board_id)
    ).mappings():
        if found["n"] > 0:
            where = (found["scenario_id"], found["sequence"], found["track"], found["key"])
            rows[where] = {k: bytes(v) if k == "order_key" else v for k, v in found.items() if k not in skip}
    members = {
        (b, r): k
        for b, r, k in session.execute(
            select(member.c.board_id, member.c.run_id, row.c.key).join(row, row.c.id == member.c.row_id)
        )
    }
    return {"rows": rows, "members": sorted(members.items())}


def rebuilt(api: Api) -> dict:
    """The board rows a full rebuild writes over the same runs (rolled back)."""
    session = api.services.factory()
    try:
        rebuild_boards(session, chunk=3)  # small chunks: repeats that span chunks are read again whole
        session.flush()
        return snapshot(session)  # a rebuild keeps the boards' ids
    finally:
        session.rollback()
        session.close()


def assert_agree(api: Api) -> None:
    with session_scope(api.services.factory) as s:
        kept = snapshot(s)
        assert s.execute(text("SELECT count(*) FROM board_dirty")).scalar_one() == 0
    full = rebuilt(api)
    assert kept == full
    spec = api.services.manifest.get("tiny")
    for sequence in (None, *(q.slug for q in spec.sequences)):
        for track in spec.tracks:
            for extra, hardware in (((), None), (("rpe_trans_cm",), None), ((), LAPTOP.hardware())):
                query = f"?track={track}&limit=500&unofficial=true" + "".join(f"&extra={k}" for k in extra)
                query += f"&hardware={hardware}" if hardware else ""
                path = "/api/v1/leaderboards/tiny" + (f"/sequences/{sequence}" if sequence else "")
                shown = api.client.get(path + query).json()
                with session_scope(api.services.factory) as s:
                    board = build_board(s, spec, sequence, track)
                    board.load(s, extra)
                    expected = board_out(
                        view(board, extra, hardware),
                        0,
                        500,
                        unofficial=True,
                        missing_datasets=datasets.missing(s, spec),
                    ).model_dump(mode="json")
                assert shown == expected, (sequence, track, extra, hardware)


def finish(api: Api, draw) -> None:
    """A new run ends (on a random config, hardware, plugin versions and visibility; some fail a sequence or are
    unofficial), or the reruns' queued runs do."""
    config, value, machine, plugins, failed, unofficial, visibility, track, queued = draw
    spec = api.services.manifest.get("tiny")
    with session_scope(api.services.factory) as s:
        waiting = s.scalars(select(models.Run).where(models.Run.status == "queued").order_by(models.Run.id)).all()
    if queued and waiting:  # every rerun's queued run ends, in one transaction
        with session_scope(api.services.factory) as s:
            for run_id in [r.id for r in waiting]:
                run = s.get_one(models.Run, run_id)
                for seq in run.submission.scenario.sequences:
                    summary = SequenceSummary(sequence=seq.slug, status="succeeded", ate_cm=value, acc_cm=value + 1)
                    run.results.append(
                        models.SequenceResult(sequence=seq, status=summary.status, error=None, metrics=summary)
                    )
                for task in run.tasks:
                    task.status = lifecycle.TaskStatus.DONE
                run.status, run.finished_at = "succeeded", utcnow()
        return
    provenance = {q.slug: (LAPTOP, SERVER, None)[(machine + i) % 3 if machine == 2 else machine] for i, q in
                  enumerate(spec.sequences)}  # fmt: skip
    if plugins:  # another plugin version is another row (server.boards.view._group_ids)
        version = {1: "0.1.0", 2: "0.2.0"}[plugins]
        provenance = {
            slug: None if p is None else p.model_copy(update={"plugins": {"field:kplanes": version}})
            for slug, p in provenance.items()
        }
    run_id = seed_run(
        api,
        "tiny",
        f"m{config}",
        {"ate_cm": value, "acc_cm": value * 2, "comp_cm": 3.0, "comp_ratio": 90.0 + value},
        provenance=provenance,
        ended={"plane-b": SequenceStatus.FAILED} if failed else None,
        track=spec.tracks[track % len(spec.tracks)],
        protocol_changes=["mapping.iters"] if unofficial == 1 else None,
        frames=(5, 8) if unofficial == 2 else None,
        config=CONFIGS[config],
        running=visibility == "private",
    )
    if visibility == "private":  # stored private, then finished
        with session_scope(api.services.factory) as s:
            run = s.get_one(models.Run, run_id)
            run.submission.visibility = "private"
        with session_scope(api.services.factory) as s:
            s.get_one(models.Run, run_id).status = "partial" if failed else "succeeded"
    elif visibility == "anonymous":
        with session_scope(api.services.factory) as s:
            s.get_one(models.Run, run_id).submission.visibility = "anonymous"


def pick(api: Api, index: int, where) -> int | None:
    with session_scope(api.services.factory) as s:
        found = s.scalars(select(models.Run.id).where(*where).order_by(models.Run.id)).all()
    return found[index % len(found)] if found else None


def act(api: Api, op: str, index: int) -> None:
    current = models.Run.is_current.is_(True)
    if op == "cancel":  # a rerun's queued run, or a running one
        run_id = pick(api, index, [current, models.Run.status.in_(("queued", "running"))])
        if run_id is not None:
            with session_scope(api.services.factory) as s:
                lifecycle.cancel(s, run_id)
    elif op == "rerun":
        run_id = pick(api, index, [current, models.Run.status.in_(lifecycle.TERMINAL)])
        if run_id is not None:
            with session_scope(api.services.factory) as s:
                lifecycle.rerun(s, s.get_one(models.Run, run_id))
    elif op == "publish":
        run_id = pick(api, index, [current])
        if run_id is not None:
            with session_scope(api.services.factory) as s:
                submission = s.get_one(models.Run, run_id).submission
                submission.visibility = {"private": "anonymous", "anonymous": "public"}.get(
                    submission.visibility, "public"
                )
    elif op == "delete":  # a whole submission, its runs and results with it
        run_id = pick(api, index, [])
        if run_id is not None:
            with session_scope(api.services.factory) as s:
                submission = s.get_one(models.Run, run_id).submission_id
                s.execute(text("DELETE FROM submission WHERE id = :id"), {"id": submission})


FINISH = st.tuples(
    st.integers(0, len(CONFIGS) - 1),
    st.sampled_from(VALUES),
    st.integers(0, 2),  # laptop, server, or mixed / unrecorded
    st.integers(0, 2),  # the built-ins alone, or a field plugin at one of two versions
    st.booleans(),  # a failed sequence
    st.integers(0, 4),  # 1: a protocol change, 2: too few frames
    st.sampled_from(("public", "public", "anonymous", "private")),
    st.integers(0, 2),  # the track
    st.booleans(),  # end a rerun's queued run, where there is one
)
OPS = st.lists(
    st.one_of(
        st.tuples(st.just("finish"), FINISH),
        st.tuples(st.sampled_from(("cancel", "rerun", "publish", "delete")), st.integers(0, 20)),
    ),
    min_size=1,
    max_size=10,
)


# no shrinking: the examples share one database, so a failing one cannot be replayed alone
@pytest.mark.slow
@settings(
    max_examples=10,  # sequences of up to 10 changes each, on each database
    deadline=None,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(ops=OPS)
def test_kept_boards_equal_boards_rebuilt_from_scratch(db_api: Api, ops):
    """The examples run one after another on one database: each leaves runs the next one changes."""
    for op, arg in ops:
        if op == "finish":
            finish(db_api, arg)
        else:
            act(db_api, op, arg)
    assert_agree(db_api)


def test_a_finished_run_is_on_its_board_in_the_transaction_that_finishes_it(db_api: Api):
    """The board's rows change with the run's commit: a reader of the next epoch sees the run, with its rank."""
    api = db_api
    first = seed_run(api, "tiny", "a", {"ate_cm": 2.0, "acc_cm": 2.0}, config=CONFIGS[0])
    rows = api.client.get("/api/v1/leaderboards/tiny").json()["rows"]
    assert [r["run_ids"] for r in rows] == [[first]]
    second = seed_run(api, "tiny", "b", {"ate_cm": 2.0, "acc_cm": 4.0}, config=CONFIGS[0])  # a repeat
    (row,) = api.client.get("/api/v1/leaderboards/tiny").json()["rows"]
    assert row["run_ids"] == [first, second] and row["n"] == 2
    assert math.isclose(row["cells"]["acc_cm"]["value"], 3.005) and row["cells"]["acc_cm"]["rank"] == 1
    assert math.isclose(row["cells"]["acc_cm"]["spread"], math.sqrt(2.0))
    better = seed_run(api, "tiny", "c", {"ate_cm": 1.0, "acc_cm": 1.0}, config=CONFIGS[1])
    ranks = {
        r["run_id"]: r["cells"]["ate_cm"]["rank"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]
    }
    assert ranks == {better: 1, second: 2}
    with session_scope(api.services.factory) as s:
        lifecycle.rerun(s, s.get_one(models.Run, better))
    ranks = {
        r["run_id"]: r["cells"]["ate_cm"]["rank"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]
    }
    assert ranks == {second: 1}
    assert_agree(api)


def test_nerfslam_db_rebuild_boards_repairs_lost_board_rows(api: Api, capsys):
    """The repair command rebuilds the rows from the runs stored; API processes read the rebuilt boards whole."""
    from engine.cli import main

    run_id = seed_run(api, "tiny", "a", {"ate_cm": 2.0, "acc_cm": 2.0}, config=CONFIGS[0])
    assert [r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]] == [run_id]
    with session_scope(api.services.factory) as s:  # the rows lost, as a broken restore would lose them
        s.execute(text("DELETE FROM board_member"))
        s.execute(text("DELETE FROM board_row"))
    assert main(["db", "rebuild-boards", "--data-dir", str(api.services.settings.data_dir)]) == 0
    assert "rebuilt the boards" in capsys.readouterr().out
    assert [r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]] == [run_id]
    assert_agree(api)


def test_only_a_transaction_that_wrote_to_a_watched_table_reads_the_triggers_notes(db_api: Api, tiny_root: Path):
    """A commit drains board_dirty only after a write to a table a board trigger watches, by the ORM or by a
    statement; reads, other tables' writes and a new submission (its queued run fires no trigger) commit
    without reading it, and the board stays exact."""
    import importlib.util

    from sqlalchemy import event

    from server.boards.state import WATCHED

    path = Path(__file__).resolve().parents[2] / "migrations" / "versions" / "0011_board_state.py"
    found = importlib.util.spec_from_file_location("board_state_migration", path)
    migration = importlib.util.module_from_spec(found)
    found.loader.exec_module(migration)
    assert WATCHED == {table for _, table, *_ in migration.TRIGGERS}

    api = db_api
    api.register_tiny(tiny_root)
    run_id = seed_run(api, "tiny", "a", {"ate_cm": 2.0, "acc_cm": 2.0}, config=CONFIGS[0])
    reads = []
    engine = api.services.engine

    def note(conn, cursor, statement, *_):
        if statement.startswith("SELECT") and "FROM board_dirty" in statement:
            reads.append(statement)

    event.listen(engine, "before_cursor_execute", note)
    try:
        with session_scope(api.services.factory) as s:
            assert s.get_one(models.Run, run_id).status == "succeeded"
        with session_scope(api.services.factory) as s:  # a table no trigger watches
            s.add(models.WriteRequest(user_id=s.get_one(models.Run, run_id).submission.token.user_id, at=utcnow()))
        submitted = api.client.post(
            "/api/v1/runs", json={"method_name": "queued", "scenario": "tiny", "preset": "quick"}, headers=api.auth
        )
        assert submitted.status_code == 202, submitted.text
        assert reads == []
        with session_scope(api.services.factory) as s:  # a statement the ORM does not track: the run leaves
            s.execute(text("UPDATE run SET is_current = false WHERE id = :id"), {"id": run_id})
        assert len(reads) == 1
    finally:
        event.remove(engine, "before_cursor_execute", note)
    assert api.client.get("/api/v1/leaderboards/tiny").json()["rows"] == []
    assert_agree(api)


def test_an_api_process_moves_the_boards_it_read_when_the_epoch_moves_without_a_reader_asking(db_api: Api):
    """The follower (server/boards/follow.py: LISTEN on PostgreSQL, polling on SQLite) moves a board this process
    has read to the epoch of a run finished in another session; no request reads the board meanwhile."""
    import time

    from server.boards.build import board_version
    from server.boards.follow import Follower

    api = db_api
    first = seed_run(api, "tiny", "a", {"ate_cm": 2.0, "acc_cm": 2.0}, config=CONFIGS[0])
    assert [r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]] == [first]
    (kept,) = api.services.boards._kept.values()
    follower = Follower(api.services)
    follower.start()
    try:
        second = seed_run(api, "tiny", "b", {"ate_cm": 1.0, "acc_cm": 1.0}, config=CONFIGS[1])
        with session_scope(api.services.factory) as s:
            epoch = board_version(s)
        deadline = time.monotonic() + 10
        while kept.mirror.version < epoch and time.monotonic() < deadline:
            time.sleep(0.01)
        assert kept.mirror.version == epoch
        assert sorted(kept.mirror.snapshot.take("lead", range(len(kept.mirror.snapshot))).tolist()) == [first, second]
    finally:
        follower.stop()
    assert sorted(r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]) == [first, second]
