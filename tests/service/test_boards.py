"""Boards that say how their numbers were made: the evaluation protocol, extra columns a user switches on,
hardware (filter, group, the mixed-hardware note), trajectory-only scenarios, CSV cells that a spreadsheet
cannot run as formulas, runs with a failed or diverged sequence (fail cells, ranked last), each sequence's own
board, paging, a cache that follows the runs, and what a board ranks: one track at a time, only official runs,
repeats as one row, the paper's printed rows beside ours."""

from __future__ import annotations

import csv
import hashlib
import html
import io
import json

import pytest
from sqlalchemy import select

from engine.metrics.catalog import RECONSTRUCTION_KEYS
from engine.provenance import Provenance
from engine.results import SequenceStatus, SequenceSummary
from server import models
from server.db import session_scope, utcnow
from server.boards.exports import csv_cell
from tests.support.service import TINY_ENGINE, Api

CPU = dict(engine_version="0.1.0", git_commit="abc", python="3.11", torch="2.13.0", open3d="0.20", numpy="2.4")
LAPTOP = Provenance(**CPU, device="cpu", cpu_model="Laptop CPU", threads=4, host="a")
SERVER = Provenance(**CPU, device="NVIDIA H100", cpu_model="EPYC", threads=16, host="b")
# the practical layout's "Targets" plus the trajectory's extras; no reconstruction metric (TUM has no mesh)
TRAJECTORY_ONLY = {"ate_cm": 2.0, "procedural_psnr": 25.0, "procedural_depth_l1_cm": 3.0, "rpe_trans_cm": 1.0}


def seed_run(
    api: Api,
    scenario: str,
    name: str,
    values: dict[str, float],
    provenance: dict[str, Provenance | None] | None = None,
    protocol: str | None = "symmetric",
    ended: dict[str, SequenceStatus] | None = None,
    running: bool = False,
    track: str | None = None,
    protocol_changes: list[str] | None = None,
    config: dict | None = None,
    frames: tuple[int, int] | None = None,
) -> int:
    """A finished engine-less run on every sequence of `scenario`, each sequence with `values` (+ its position
    / 100, so means are known) and its provenance; `ended` fails or diverges some sequences (a failed one has
    no numbers, a diverged one keeps them, as the worker stores them); `running`: its results are stored but it
    is still running under a claim (token "claim"), for lifecycle.finish to end it; returns the run id."""
    ended = ended or {}
    with session_scope(api.services.factory) as s:
        token = s.scalars(select(models.ApiToken)).first()
        sc = s.scalar(select(models.Scenario).where(models.Scenario.slug == scenario))
        sub = models.Submission(
            scenario=sc,
            token_id=token.id,
            kind="external" if config is None else "engine",
            method_name=name,
            preset=None,
            overrides=[],
            config=config,
            config_sha256=None if config is None else hashlib.sha256(repr(sorted(config.items())).encode()).hexdigest(),
            track=track or api.services.manifest.get(scenario).default_track,
            protocol_changes=protocol_changes or [],
            sequence_slugs=[q.slug for q in sc.sequences],
            request_sha256=hashlib.sha256(name.encode()).hexdigest(),
        )
        s.add(sub)
        status = "running" if running else "partial" if ended else "succeeded"
        run = models.Run(
            number=1,
            status=status,
            started_at=utcnow(),
            finished_at=None if running else utcnow(),
        )
        sub.runs.append(run)
        for position, seq in enumerate(sc.sequences):
            ending = ended.get(seq.slug, SequenceStatus.SUCCEEDED)
            numbers = {} if ending == SequenceStatus.FAILED else {k: v + position / 100 for k, v in values.items()}
            summary = SequenceSummary(
                sequence=seq.slug,
                status=ending,
                error=None if ending == SequenceStatus.SUCCEEDED else f"{ending} at frame 3",
                protocol=protocol,
                provenance=(provenance or {}).get(seq.slug),
                frames=None if frames is None else frames[0],
                frames_total=None if frames is None else frames[1],
                **numbers,
            )
            run.results.append(
                models.SequenceResult(sequence=seq, status=summary.status, error=summary.error, metrics=summary)
            )
        s.flush()
        return run.id


def ranked(cell: dict) -> dict:
    """A board cell's value, rank and mark (its spread and the paper's value are other tests' subject)."""
    return {k: cell[k] for k in ("value", "rank", "mark")}


def board(api: Api, scenario: str, query: str = "") -> dict:
    resp = api.client.get(f"/api/v1/leaderboards/{scenario}{query}")
    assert resp.status_code == 200, resp.text
    return resp.json()


def test_csv_cells_that_a_spreadsheet_would_run_get_a_quote():
    for text in ('=HYPERLINK("x")', "+1", "-2+3", "@SUM(A1)", "\tx", "\rx"):
        assert csv_cell(text) == "'" + text
    assert csv_cell("Dense grid = good") == "Dense grid = good"  # only a leading character makes a formula
    assert csv_cell("SDF(direct)") == "SDF(direct)"


def test_a_method_name_cannot_inject_a_formula_into_the_export(api: Api):
    seed_run(api, "tiny", "=cmd|' /C calc'!A0", {"ate_cm": -1.0, "acc_cm": 1.0}, protocol="symmetric")
    body = api.client.get("/api/v1/leaderboards/tiny?format=csv").text
    header, row = list(csv.reader(io.StringIO(body)))
    assert row[header.index("method")] == "'=cmd|' /C calc'!A0"
    assert row[header.index("ate_cm")] == "-0.99"  # a number stays a number, even when negative
    assert row[header.index("protocol")] == "symmetric"


def test_boards_and_exports_name_the_protocol_of_their_numbers(api: Api):
    seed_run(api, "tiny", "new", {"ate_cm": 1.0, "acc_cm": 1.0}, protocol="symmetric")
    seed_run(api, "tiny", "old", {"ate_cm": 2.0, "acc_cm": 2.0}, protocol=None)  # stored before protocols
    out = board(api, "tiny")
    assert out["protocol"] == "symmetric"
    assert {r["method_name"]: r["protocol"] for r in out["rows"]} == {"new": "symmetric", "old": "unrecorded"}
    latex = api.client.get("/api/v1/leaderboards/tiny?format=latex").text
    assert r"Evaluation protocol: symmetric. $^\dagger$: protocol unrecorded." in latex
    (old,) = [line for line in latex.splitlines() if " & old" in line]
    (new,) = [line for line in latex.splitlines() if " & new" in line]
    assert r"$^\dagger$ &" in old and r"\dagger" not in new
    page = api.client.get("/scenarios/tiny").text
    assert 'data-protocol="symmetric"' in page and "protocol unrecorded</span>" in page


def test_extra_columns_are_switched_on_by_query_and_move_no_top_mark(api: Api):
    first = seed_run(api, "tiny", "first", {"ate_cm": 1.0, "acc_cm": 1.0, "rpe_trans_cm": 5.0, "ate_rot_deg": 2.0})
    seed_run(api, "tiny", "second", {"ate_cm": 2.0, "acc_cm": 2.0, "rpe_trans_cm": 1.0, "ate_rot_deg": 1.0})
    default = board(api, "tiny")
    assert "rpe_trans_cm" not in [c["key"] for c in default["columns"]]  # the paper's columns by default
    extra = board(api, "tiny", "?extra=trajectory")
    keys = [c["key"] for c in extra["columns"]]
    assert keys[-3:] == ["ate_rot_deg", "rpe_trans_cm", "rpe_rot_deg"]  # catalog order, after the layout's
    assert {c["group"] for c in extra["columns"][-3:]} == {"Extra"}
    rows = {r["method_name"]: r for r in extra["rows"]}
    assert ranked(rows["second"]["cells"]["rpe_trans_cm"]) == {"value": pytest.approx(1.005), "rank": 1, "mark": "best"}
    assert rows["first"]["per_sequence"]["plane-b"]["rpe_trans_cm"] == pytest.approx(5.01)
    # the extra columns' bests leave the paper's superscripts as they are
    assert [r["top_mark"] for r in extra["rows"]] == [r["top_mark"] for r in default["rows"]]
    assert rows["first"]["top_mark"] == 1 and rows["first"]["run_id"] == first
    same = board(api, "tiny", "?extra=rpe_trans_cm,ate_rot_deg&extra=rpe_rot_deg&extra=ate_cm")
    assert [c["key"] for c in same["columns"]] == keys  # a layout key asked again is not doubled
    csv_head = api.client.get("/api/v1/leaderboards/tiny?format=csv&extra=rpe_rot_deg").text.splitlines()[0]
    assert "mapping_ms,rpe_rot_deg,acc_cm_sd" in csv_head and csv_head.endswith(
        "mapping_ms_sd,rpe_rot_deg_sd,top_mark,track,official,unofficial_reasons,published_row,protocol,hardware,"
        "plugins,failed,submitter,authors,paper_url,code_url"
    )
    page = api.client.get("/scenarios/tiny?extra=rpe_trans_cm&sort=rpe_trans_cm").text
    assert '<th data-key="rpe_trans_cm"' in page and "extra=rpe_trans_cm&amp;format=csv" in page


@pytest.mark.parametrize("path", ["/api/v1/leaderboards/tiny", "/scenarios/tiny"])
def test_an_unknown_extra_column_is_a_400_naming_it(api: Api, path: str):
    resp = api.client.get(f"{path}?extra=rpe_trans_cm,fps")
    assert resp.status_code == 400
    text = html.unescape(resp.text)  # the page escapes the quotes
    assert "extra='fps' is not a metric" in text and "rpe_rot_deg" in text


def test_a_board_mixing_hardware_says_so_beside_the_timings_and_filters_by_hardware(api: Api):
    timing = {"ate_cm": 1.0, "acc_cm": 1.0, "tracking_ms": 100.0, "mapping_ms": 900.0}
    laptop = seed_run(api, "tiny", "laptop", timing, {"plane-a": LAPTOP, "plane-b": LAPTOP})
    gpu = seed_run(api, "tiny", "gpu", {**timing, "tracking_ms": 10.0}, {"plane-a": SERVER, "plane-b": SERVER})
    split = seed_run(api, "tiny", "split", {**timing, "tracking_ms": 5.0}, {"plane-a": LAPTOP, "plane-b": SERVER})
    out = board(api, "tiny")
    by_run = {r["run_id"]: r for r in out["rows"]}
    assert by_run[laptop]["hardware"] == "Laptop CPU (4 threads)"
    assert by_run[gpu]["hardware"] == "NVIDIA H100" and by_run[split]["hardware"] == "mixed"
    assert out["mixed_hardware"] and out["hardware"] == ["Laptop CPU (4 threads)", "NVIDIA H100", "mixed"]
    page = api.client.get("/scenarios/tiny").text
    assert 'id="hardware-note"' in page
    assert "Tracking and Mapping come from different hardware: Laptop CPU (4 threads); NVIDIA H100; mixed" in page
    assert page.count('class="note-mark"') == 2  # on the two timing columns
    # one machine's board: its runs only, ranked among themselves, no note
    only = board(api, "tiny", "?hardware=NVIDIA%20H100")
    assert [r["run_id"] for r in only["rows"]] == [gpu] and not only["mixed_hardware"]
    assert only["rows"][0]["cells"]["tracking_ms"]["rank"] == 1
    assert "hardware-note" not in api.client.get("/scenarios/tiny?hardware=NVIDIA%20H100").text
    assert board(api, "tiny", "?hardware=nothing%20here")["rows"] == []
    grouped = api.client.get("/scenarios/tiny?group=hardware").text
    heads = [h for h in ("Laptop CPU (4 threads)</th>", "NVIDIA H100</th>", "mixed</th>") if h in grouped]
    assert len(heads) == 3 and grouped.index(heads[0]) < grouped.index(heads[1]) < grouped.index(heads[2])
    bad = api.client.get("/scenarios/tiny?group=colour")
    assert bad.status_code == 400 and "group=&#39;colour&#39;: use one of g, hardware" in bad.text


def test_one_machine_has_no_hardware_note():
    # the note is a function of the board alone: same hardware everywhere, nothing to say
    from server.routers.pages.boards import hardware_note
    from server.schemas import LeaderboardOut, MetricOut

    tracking = MetricOut(
        key="tracking_ms", label="Tracking", unit="ms", direction="lower", precision=0, group="g", marked_ranks=2
    )
    one = LeaderboardOut(scenario="x", sequence=None, columns=[tracking], rows=[], hardware=["cpu"])
    assert hardware_note(one) is None
    two = one.model_copy(update={"hardware": ["a", "b"], "mixed_hardware": True})
    assert hardware_note(two) == "Tracking come from different hardware: a; b. " + (
        "Filter or group by hardware to compare like with like."
    )
    assert hardware_note(two.model_copy(update={"columns": []})) is None  # no timing column shown: no note


def test_trajectory_only_scenarios_rank_without_reconstruction_columns(api: Api):
    spec = api.services.manifest.get("tum")
    assert spec.protocol == "paper"
    assert not {c.metric.key for c in spec.columns} & set(RECONSTRUCTION_KEYS)
    assert not {c.metric.key for c in api.services.manifest.get("scannet").columns} & set(RECONSTRUCTION_KEYS)
    better = seed_run(api, "tum", "better", TRAJECTORY_ONLY, protocol="paper")
    worse = seed_run(api, "tum", "worse", {k: v * 2 for k, v in TRAJECTORY_ONLY.items()}, protocol="paper")
    out = board(api, "tum")
    assert [c["key"] for c in out["columns"]] == ["ate_cm", "procedural_psnr", "procedural_depth_l1_cm"]
    rows = {r["run_id"]: r for r in out["rows"]}
    assert ranked(rows[better]["cells"]["ate_cm"]) == {"value": pytest.approx(2.01), "rank": 1, "mark": "best"}
    assert rows[worse]["cells"]["procedural_psnr"]["rank"] == 1  # higher is better
    assert rows[better]["top_mark"] == 1 and rows[worse]["top_mark"] == 2
    page = api.client.get("/scenarios/tum").text
    assert f'data-run="{better}"' in page and 'data-key="acc_cm"' not in page


def test_compare_names_each_runs_hardware_and_warns_when_they_differ(api: Api):
    values = {"ate_cm": 1.0, "tracking_ms": 10.0}
    laptop = seed_run(api, "tiny", "laptop", values, {"plane-a": LAPTOP, "plane-b": LAPTOP})
    also = seed_run(api, "tiny", "laptop too", values, {"plane-a": LAPTOP, "plane-b": LAPTOP})
    gpu = seed_run(api, "tiny", "gpu", values, {"plane-a": SERVER, "plane-b": SERVER})
    same = api.client.get(f"/compare?run={laptop}&run={also}").text
    assert "Laptop CPU (4 threads) · protocol symmetric" in same and 'id="hardware-note"' not in same
    differ = api.client.get(f"/compare?run={laptop}&run={gpu}").text
    assert 'id="hardware-note"' in differ and "NVIDIA H100 · protocol symmetric" in differ


FAILED, DIVERGED = SequenceStatus.FAILED, SequenceStatus.DIVERGED


def test_a_run_with_a_failed_or_diverged_sequence_stays_on_the_board_after_the_complete_runs(db_api: Api):
    api = db_api
    # the best numbers everywhere, but plane-a failed: no mean, no rank, last
    broken = seed_run(api, "tiny", "broken", {"ate_cm": 0.1, "acc_cm": 0.1}, ended={"plane-a": FAILED})
    lost = seed_run(api, "tiny", "lost", {"ate_cm": 0.2, "acc_cm": 0.2}, ended={"plane-a": DIVERGED, "plane-b": FAILED})
    good = seed_run(api, "tiny", "good", {"ate_cm": 1.0, "acc_cm": 3.0})
    fine = seed_run(api, "tiny", "fine", {"ate_cm": 2.0, "acc_cm": 2.0})
    out = board(api, "tiny")
    assert [r["run_id"] for r in out["rows"]] == [good, fine, broken, lost]  # fewest failed sequences first
    assert out["total"] == 4
    rows = {r["run_id"]: r for r in out["rows"]}
    # the complete runs are ranked among themselves, as if the others were not there
    assert ranked(rows[good]["cells"]["ate_cm"]) == {"value": pytest.approx(1.005), "rank": 1, "mark": "best"}
    assert ranked(rows[fine]["cells"]["acc_cm"]) == {"value": pytest.approx(2.005), "rank": 1, "mark": "best"}
    assert rows[good]["complete"] and rows[good]["sequence_status"] == {"plane-a": "succeeded", "plane-b": "succeeded"}
    assert (rows[good]["top_mark"], rows[fine]["top_mark"]) == (1, 1)
    # a clear null per cell and a status per sequence
    assert not rows[broken]["complete"] and rows[broken]["top_mark"] is None
    assert rows[broken]["sequence_status"] == {"plane-a": "failed", "plane-b": "succeeded"}
    assert ranked(rows[broken]["cells"]["ate_cm"]) == {"value": None, "rank": None, "mark": None}
    assert rows[broken]["per_sequence"]["plane-a"]["ate_cm"] is None
    assert rows[broken]["per_sequence"]["plane-b"]["ate_cm"] == pytest.approx(0.11)
    # a diverged sequence's numbers stay on the run page, not on the board
    assert rows[lost]["sequence_status"] == {"plane-a": "diverged", "plane-b": "failed"} and rows[lost]["diverged"] == [
        "plane-a"
    ]
    assert rows[lost]["per_sequence"]["plane-a"]["ate_cm"] is None
    results = api.client.get(f"/api/v1/runs/{lost}/results").json()
    assert results[0]["metrics"]["ate_cm"] == pytest.approx(0.2)

    table = list(csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv").text)))
    assert [r["run_id"] for r in table] == [str(good), str(fine), str(broken), str(lost)]
    assert (table[2]["ate_cm"], table[2]["acc_cm"], table[2]["failed"]) == ("fail", "fail", "plane-a")
    assert (table[3]["failed"], table[0]["failed"], table[0]["ate_cm"]) == ("plane-a;plane-b", "", "1.00")
    latex = api.client.get("/api/v1/leaderboards/tiny?format=latex").text
    (line,) = [line for line in latex.splitlines() if " & broken" in line]
    assert line.count("& fail") == len(out["columns"])
    assert "fail: a sequence failed or diverged: broken (plane-a); lost (plane-a, plane-b)." in latex

    page = api.client.get("/scenarios/tiny").text
    assert page.index(f'data-run="{fine}"') < page.index('id="incomplete"') < page.index(f'data-run="{broken}"')
    assert f'data-run="{broken}" data-kind="external" data-complete="false"' in page
    assert page.count('class="fail" title="plane-a failed">fail</td>') == len(out["columns"])
    assert 'data-failed="plane-a" title="failed on plane-a">failed plane-a</span>' in page
    per_sequence = api.client.get("/scenarios/tiny?per_sequence=ate_cm").text
    assert 'class="per-sequence fail" data-sequence="plane-a" title="failed">fail</td>' in per_sequence
    assert '<td class="per-sequence" data-sequence="plane-b">0.11</td>' in per_sequence
    assert "4 rows, 2 with a failed or diverged sequence" in page


def test_each_sequence_has_its_own_board_where_only_its_own_failures_count(db_api: Api):
    api = db_api
    broken = seed_run(api, "tiny", "broken", {"ate_cm": 0.1}, ended={"plane-a": FAILED})
    good = seed_run(api, "tiny", "good", {"ate_cm": 1.0})
    on_a = board(api, "tiny", "/sequences/plane-a")
    assert on_a["sequence"] == "plane-a" and [r["run_id"] for r in on_a["rows"]] == [good, broken]
    assert on_a["rows"][1]["sequence_status"] == {"plane-a": "failed"} and not on_a["rows"][1]["complete"]
    on_b = board(api, "tiny", "/sequences/plane-b")  # broken ran plane-b fine: it leads there
    assert [r["run_id"] for r in on_b["rows"]] == [broken, good]
    assert ranked(on_b["rows"][0]["cells"]["ate_cm"]) == {"value": pytest.approx(0.11), "rank": 1, "mark": "best"}
    assert on_b["rows"][0]["top_mark"] == 1 and on_b["rows"][0]["complete"]

    scenario_page = api.client.get("/scenarios/tiny").text
    assert 'href="/scenarios/tiny/sequences/plane-a" data-sequence-board="plane-a"' in scenario_page
    page = api.client.get("/scenarios/tiny/sequences/plane-b").text
    assert "<h1>Tiny analytic plane: plane-b</h1>" in page and '<a href="/scenarios/tiny">All sequences</a>' in page
    assert page.index(f'data-run="{broken}"') < page.index(f'data-run="{good}"') and 'id="incomplete"' not in page
    assert "/api/v1/leaderboards/tiny/sequences/plane-b?format=csv" in page
    assert 'name="per_sequence"' not in page  # one sequence: nothing to split
    sorted_a = api.client.get("/scenarios/tiny/sequences/plane-a?sort=ate_cm&order=desc").text
    assert sorted_a.index(f'data-run="{good}"') < sorted_a.index(f'data-run="{broken}"')  # failures stay last
    missing = api.client.get("/scenarios/tiny/sequences/plane-z")
    assert missing.status_code == 404 and "Its sequences are: plane-a, plane-b." in missing.text


def test_the_board_json_is_paged_and_the_exports_hold_every_row(db_api: Api):
    api = db_api
    ids = [seed_run(api, "tiny", f"m{i}", {"ate_cm": 1.0 + i, "acc_cm": 1.0}) for i in range(5)]
    first = board(api, "tiny", "?limit=2")
    assert (first["total"], first["offset"], first["limit"]) == (5, 0, 2)
    assert [r["run_id"] for r in first["rows"]] == ids[:2]
    last = board(api, "tiny", "?limit=2&offset=4")
    assert [r["run_id"] for r in last["rows"]] == ids[4:]
    assert last["rows"][0]["cells"]["ate_cm"]["rank"] == 5  # ranked on the whole board, not the page
    assert len(board(api, "tiny")["rows"]) == 5 and board(api, "tiny")["limit"] == 100
    body = api.client.get("/api/v1/leaderboards/tiny?format=csv&limit=1").text
    assert len(body.splitlines()) == 6  # the header and every row
    for query, field in (("limit=0", "query.limit"), ("limit=501", "query.limit"), ("offset=-1", "query.offset")):
        resp = api.client.get(f"/api/v1/leaderboards/tiny?{query}")
        assert resp.status_code == 422 and field in resp.text


def test_a_board_is_built_with_two_queries_and_reads_an_extra_metric_with_one_more(db_api: Api):
    """The runs, then their results with the layout's metrics read by the database: two statements however many
    runs there are; an extra column asked later is one more statement, and a failed sequence gives no number."""
    api = db_api
    import math

    from sqlalchemy import event

    from server.boards.build import build_board

    seed_run(api, "tiny", "one", {"ate_cm": 1.0, "rpe_trans_cm": 0.5}, ended={"plane-b": DIVERGED})
    seed_run(api, "tiny", "two", {"ate_cm": 2.0, "rpe_trans_cm": 0.25})
    seed_run(api, "tiny", "three", {"ate_cm": 3.0})
    statements: list[str] = []
    engine = api.services.factory.kw["bind"]
    listen = lambda *args: statements.append(args[2])  # noqa: E731 (conn, cursor, statement, ...)
    event.listen(engine, "before_cursor_execute", listen)
    try:
        with session_scope(api.services.factory) as s:
            built = build_board(s, api.services.manifest.get("tiny"), None, "quick")
            assert len(statements) == 2
            built.load(s, ["rpe_trans_cm", "ate_cm"])  # ate_cm is read already
            assert len(statements) == 3
    finally:
        event.remove(engine, "before_cursor_execute", listen)
    assert [e.method_name for e in built.entries] == ["one", "two", "three"]
    assert [e.complete for e in built.entries] == [False, True, True]
    ate, rpe = built.values("ate_cm"), built.values("rpe_trans_cm")
    assert ate[0, 0] == 1.0 and math.isnan(ate[0, 1])  # plane-b diverged: no number on the board
    assert ate[1].tolist() == [2.0, 2.01] and ate[2].tolist() == [3.0, 3.01]  # seed_run adds position / 100
    assert rpe[1].tolist() == [0.25, 0.26] and math.isnan(rpe[2, 0])  # not stored: no value


def test_the_board_epoch_advances_with_what_the_boards_read_and_nothing_else(db_api: Api):
    """The database's triggers (migration 0006): a run finishing, a rerun and a publish each advance the epoch
    in their own transaction; a queued run, its claim and its progress do not."""
    from sqlalchemy import update

    from server import lifecycle
    from server.boards.build import board_version

    api = db_api

    def epoch() -> int:
        with session_scope(api.services.factory) as s:
            return board_version(s)

    start = epoch()
    done = seed_run(api, "tiny", "done", {"ate_cm": 2.0})
    assert epoch() == start + 1  # stored finished: on the boards
    late = seed_run(api, "tiny", "late", {"ate_cm": 1.0}, running=True)
    with session_scope(api.services.factory) as s:  # still running: a progress row and a lease renewal
        s.execute(update(models.Run).where(models.Run.id == late).values(claim_count=2))
    assert epoch() == start + 1
    with session_scope(api.services.factory) as s:
        lifecycle.settle(s, s.get(models.Run, late))
    assert epoch() == start + 2
    resp = api.client.post(f"/api/v1/runs/{done}/rerun", headers=api.auth)
    assert resp.status_code == 202, resp.text
    after_rerun = epoch()
    assert after_rerun > start + 2  # the action and the old run leaving the boards (the new one is queued)
    with session_scope(api.services.factory) as s:  # the rerun's claim: queued -> running, off the boards both
        s.execute(update(models.Run).where(models.Run.id == resp.json()["id"]).values(status="running"))
    assert epoch() == after_rerun


def test_a_metric_that_is_not_finite_is_stored_as_null(db_api: Api):
    """JSON has no NaN (PostgreSQL refuses it, SQLite's JSON functions fail on a document holding one): a
    summary's NaN or infinite metric is stored null, and the board shows no value there."""
    from sqlalchemy import text

    api = db_api
    run_id = seed_run(api, "tiny", "nan", {"ate_cm": float("nan"), "acc_cm": float("inf"), "comp_cm": 1.0})
    with session_scope(api.services.factory) as s:
        stored = s.execute(text(f"SELECT metrics FROM sequence_result WHERE run_id = {run_id}")).scalars().all()
    for document in stored:
        summary = document if isinstance(document, dict) else json.loads(document)  # JSONB / JSON text
        assert summary["ate_cm"] is None and summary["acc_cm"] is None and summary["comp_cm"] in (1.0, 1.01)
    (row,) = board(api, "tiny")["rows"]
    assert row["cells"]["ate_cm"]["value"] is None and row["cells"]["comp_cm"]["value"] == 1.005


def test_the_board_cache_follows_finishes_reruns_and_cancels(db_api: Api):
    from server import lifecycle

    api = db_api
    first = seed_run(api, "tiny", "first", {"ate_cm": 2.0})
    assert [r["run_id"] for r in board(api, "tiny")["rows"]] == [first]  # built and cached
    # a run that was running finishes (as the worker ends it): the cached board takes it in, ranked first
    late = seed_run(api, "tiny", "late", {"ate_cm": 1.0}, running=True)
    assert [r["run_id"] for r in board(api, "tiny")["rows"]] == [first]
    with session_scope(api.services.factory) as s:  # its last sequence stored: the run settles as the worker's
        assert lifecycle.settle(s, s.get(models.Run, late)) == lifecycle.RunStatus.SUCCEEDED
    rows = board(api, "tiny")["rows"]
    assert [r["run_id"] for r in rows] == [first, late] and rows[1]["cells"]["ate_cm"]["rank"] == 1
    assert "late" in api.client.get("/scenarios/tiny").text
    # a rerun: the old run leaves every view and export at once; cancelling the rerun brings nothing back
    resp = api.client.post(f"/api/v1/runs/{late}/rerun", headers=api.auth)
    assert resp.status_code == 202, resp.text
    assert [r["run_id"] for r in board(api, "tiny")["rows"]] == [first]
    exported = csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv").text))
    assert [r["run_id"] for r in exported] == [str(first)]
    assert 'data-run="' + str(late) + '"' not in api.client.get("/scenarios/tiny").text
    assert api.client.post(f"/api/v1/runs/{resp.json()['id']}/cancel", headers=api.auth).status_code == 202
    assert [r["run_id"] for r in board(api, "tiny")["rows"]] == [first]
    assert [r["run_id"] for r in board(api, "tiny", "/sequences/plane-a")["rows"]] == [first]


# ------------------------------------------------------------------ what a board ranks (docs/protocol.md)

DENSE_DIRECT = {"field": {"type": "dense", "structure": "coupled_base"}, "renderer": {"type": "sdf_direct"}}


def test_runs_of_another_track_never_share_a_ranking(api: Api):
    paper = seed_run(api, "tiny", "paper run", {"ate_cm": 1.0}, track="paper")
    quick = seed_run(api, "tiny", "quick run", {"ate_cm": 2.0}, track="quick")
    default = board(api, "tiny")
    assert default["track"] == "quick" and default["tracks"] == ["quick", "tiny", "paper"]
    assert [r["run_id"] for r in default["rows"]] == [quick] and default["rows"][0]["track"] == "quick"
    assert ranked(default["rows"][0]["cells"]["ate_cm"]) == {"value": pytest.approx(2.005), "rank": 1, "mark": "best"}
    on_paper = board(api, "tiny", "?track=paper")
    assert [r["run_id"] for r in on_paper["rows"]] == [paper] and on_paper["rows"][0]["track"] == "paper"
    assert board(api, "tiny", "?track=tiny")["rows"] == []
    csv_rows = list(
        csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv&track=paper").text))
    )
    assert [(r["run_id"], r["track"]) for r in csv_rows] == [(str(paper), "paper")]
    assert "Track: paper." in api.client.get("/api/v1/leaderboards/tiny?format=latex&track=paper").text
    page = api.client.get("/scenarios/tiny?track=paper").text
    assert f'data-run="{paper}"' in page and f'data-run="{quick}"' not in page
    assert '<strong data-track="paper" aria-current="page">paper</strong>' in page
    assert f'data-run="{quick}"' in api.client.get("/scenarios/tiny").text


def test_an_unknown_track_is_a_422_naming_the_valid_ones_and_stores_nothing(api: Api, tiny_root):
    api.register_tiny(tiny_root)
    resp = api.client.get("/api/v1/leaderboards/tiny?track=fast")
    assert resp.status_code == 422 and resp.json()["detail"][0]["field"] == "track"
    assert "'fast' is not a track of scenario 'tiny'; its tracks: quick, tiny, paper" in resp.text
    before = api.counts()
    run = {"method_name": "m", "scenario": "tiny", "preset": "quick"}
    for body, says in [
        ({**run, "track": "fast"}, "'fast' is not a track of scenario 'tiny'; its tracks: quick, tiny, paper"),
        ({**run, "track": "paper"}, "track 'paper' runs preset 'paper', not 'quick'"),
    ]:
        resp = api.client.post("/api/v1/runs", json=body, headers=api.auth)
        assert resp.status_code == 422, resp.text
        assert resp.json()["detail"][0]["field"] == "track" and says in resp.text
    assert api.counts() == before
    assert api.client.get("/scenarios/tiny?track=fast").status_code == 400


def test_a_submission_that_changes_a_protocol_key_is_stored_as_unofficial(api: Api, tiny_root):
    api.register_tiny(tiny_root)
    tiny = ["field.type=hash", *TINY_ENGINE]  # the tiny track's protocol (tests/support/service.py)
    body = {
        "method_name": "12 frames",
        "scenario": "tiny",
        "preset": "quick",
        "track": "tiny",
        "overrides": [*tiny, "max_frames=12"],
    }
    resp = api.client.post("/api/v1/runs", json=body, headers=api.auth)
    assert resp.status_code == 202, resp.text
    out = resp.json()
    assert (out["track"], out["official"], out["protocol_changes"]) == ("tiny", False, ["max_frames"])
    method_only = {**body, "method_name": "hash", "overrides": [*tiny, "seed=3", "renderer.type=sdf_density"]}
    out = api.client.post("/api/v1/runs", json=method_only, headers=api.auth).json()
    assert (out["track"], out["official"], out["protocol_changes"]) == ("tiny", True, [])
    validated = api.client.post("/api/v1/runs/validate", json={**body, "track": None}).json()
    assert validated["track"] == "quick" and "mapping.first_iters" in validated["protocol_changes"]
    plain = api.client.post("/api/v1/runs/validate", json={**body, "track": None, "overrides": []}).json()
    assert (plain["track"], plain["protocol_changes"]) == ("quick", [])  # the default track's preset as it is
    with session_scope(api.services.factory) as s:
        stored = {sub.method_name: sub.protocol_changes for sub in s.scalars(select(models.Submission))}
    assert stored == {"12 frames": ["max_frames"], "hash": []}


def test_unofficial_runs_are_never_ranked_or_marked_and_name_their_reasons(api: Api):
    fair = seed_run(api, "tiny", "fair", {"ate_cm": 2.0, "acc_cm": 2.0})
    short = seed_run(api, "tiny", "12 frames", {"ate_cm": 0.1, "acc_cm": 0.1}, protocol_changes=["max_frames"])
    partial = seed_run(api, "tiny", "partial trajectory", {"ate_cm": 0.2, "acc_cm": 0.2}, frames=(12, 120))
    out = board(api, "tiny")
    assert [r["run_id"] for r in out["rows"]] == [fair] and out["unofficial"] == [] and out["unofficial_total"] == 2
    assert out["rows"][0]["cells"]["ate_cm"]["mark"] == "best" and out["rows"][0]["top_mark"] == 1
    shown = board(api, "tiny", "?unofficial=true")
    assert [r["run_id"] for r in shown["rows"]] == [fair]
    unofficial = {r["run_id"]: r for r in shown["unofficial"]}
    assert unofficial[short]["unofficial_reasons"] == ["changes max_frames"]
    assert unofficial[partial]["unofficial_reasons"] == [
        "trajectory has 12 of 120 frames on plane-a",
        "trajectory has 12 of 120 frames on plane-b",
    ]
    for row in unofficial.values():
        assert not row["official"] and row["top_mark"] is None
        assert all(cell["rank"] is None and cell["mark"] is None for cell in row["cells"].values())
    assert unofficial[short]["cells"]["ate_cm"]["value"] == pytest.approx(0.105)  # shown, not ranked
    # the exports: without the flag only the ranked row; with it the unofficial ones too, saying so
    plain = list(csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv").text)))
    assert [r["run_id"] for r in plain] == [str(fair)]
    flagged = list(
        csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv&unofficial=true").text))
    )
    by_id = {r["run_id"]: r for r in flagged}
    assert by_id[str(short)]["official"] == "no" and by_id[str(short)]["unofficial_reasons"] == "changes max_frames"
    assert by_id[str(short)]["top_mark"] == "" and by_id[str(fair)]["top_mark"] == "1"
    latex = api.client.get("/api/v1/leaderboards/tiny?format=latex&unofficial=true").text
    assert r"\rotatebox{90}{unofficial}" in latex and "unofficial: changes max_frames" in latex
    page = api.client.get("/scenarios/tiny").text
    assert f'data-run="{short}"' not in page and "Show unofficial runs (2)" in page
    page = api.client.get("/scenarios/tiny?unofficial=1").text
    unofficial_block = page[page.index('id="unofficial"') :]
    assert f'data-run="{short}" data-official="false"' in unofficial_block
    assert '<span class="badge unofficial" data-reason>changes max_frames</span>' in unofficial_block


def test_repeats_of_one_config_are_one_row_with_n_and_the_spread(api: Api):
    first = seed_run(api, "tiny", "dense", {"ate_cm": 1.0}, config=DENSE_DIRECT)
    second = seed_run(api, "tiny", "dense again", {"ate_cm": 1.2}, config=DENSE_DIRECT)
    other = seed_run(api, "tiny", "hash", {"ate_cm": 1.5}, config={**DENSE_DIRECT, "field": {"type": "hash"}})
    rows = board(api, "tiny")["rows"]
    assert [(r["run_ids"], r["n"]) for r in rows] == [([first, second], 2), ([other], 1)]
    ate = rows[0]["cells"]["ate_cm"]
    # the runs' means are 1.005 and 1.205: their mean and sample standard deviation
    assert ate["value"] == pytest.approx(1.105) and ate["spread"] == pytest.approx(0.2 / 2**0.5)
    assert rows[0]["run_id"] == second and rows[0]["per_sequence"]["plane-b"]["ate_cm"] == pytest.approx(1.11)
    assert rows[1]["cells"]["ate_cm"]["spread"] is None
    page = api.client.get("/scenarios/tiny").text
    assert (
        '<span class="badge repeats" data-n="2">n = 2</span>' in page and '<span class="spread"> ± 0.14</span>' in page
    )


def test_a_fresh_lab_board_shows_the_papers_rows_and_says_what_is_missing(api: Api):
    from engine.paper import published

    out = board(api, "lab")
    assert (out["available"], out["missing_datasets"], out["rows"]) == (False, ["replica"], [])
    table3 = published.table("table3")
    printed = {r["row"]: r for r in out["published"]}
    assert len(printed) == 16 and all(r["source"] == "paper" for r in out["published"])  # 15 F x G + NICE-SLAM
    for row in table3.rows:  # every printed value of Table 3 on the board, with its marks
        for key, value in row.values.items():
            assert printed[row.row]["cells"][key] == {"value": value, "mark": row.marks.get(key)}
    assert printed["SDF(direct) / Dense"]["top_mark"] == 1 and printed["Lab / NICE-SLAM"]["method"] == "NICE-SLAM"
    practical = board(api, "practical")
    assert len(practical["published"]) == 13 and practical["missing_datasets"] == ["neuralrgbd"]
    hybrid = next(r for r in practical["published"] if r["row"] == "SDF(direct) / Hybrid")
    assert hybrid["cells"]["ate_cm"] == {"value": 1.86, "mark": "best"}
    assert board(api, "lab", "?track=quick")["published"] == []  # the paper's numbers are of its protocol
    assert board(api, "lab", "?published=false")["published"] == []
    page = api.client.get("/scenarios/lab").text
    assert 'data-missing-dataset="replica"' in page and "nerfslam datasets register replica" in page
    assert 'id="figures"' not in page  # no empty figure
    assert page.count('data-source="paper"') == 16
    dense_density = page[page.index('data-row="SDF(density) / Dense"') :]
    assert '<td data-key="ate_cm" class="best">1.31</td>' in dense_density[: dense_density.index("</tr>")]
    assert 'data-source="paper"' not in api.client.get("/scenarios/lab?paper=0").text


def test_a_measured_row_shows_its_difference_to_the_papers_row(api: Api):
    run = seed_run(api, "lab", "dense direct", {"ate_cm": 1.0}, config=DENSE_DIRECT)
    row = board(api, "lab")["rows"][0]
    assert row["run_id"] == run and row["published_row"] == "Table 3, SDF(direct) / Dense"
    ate = row["cells"]["ate_cm"]  # the mean over room0..office4 is 1.0 + 0.035
    assert ate["published"] == 1.37 and ate["vs_published"] == pytest.approx(1.035 - 1.37)
    assert row["cells"]["acc_cm"]["published"] == 1.65 and row["cells"]["acc_cm"]["vs_published"] is None
    assert 'data-vs-paper="-0.34"' in api.client.get("/scenarios/lab").text  # drawn as "-0.34 vs paper"
    run_page = api.client.get(f"/runs/{run}").text
    beside = run_page[run_page.index('id="vs-paper"') :]
    assert "Table 3, SDF(direct) / Dense" in beside
    difference = beside[beside.index('data-source="difference"') :]
    assert '<td data-key="ate_cm">-0.34</td>' in difference[: difference.index("</tr>")]
    unofficial = seed_run(api, "lab", "short", {"ate_cm": 1.0}, config=DENSE_DIRECT, protocol_changes=["max_frames"])
    short_page = api.client.get(f"/runs/{unofficial}").text
    assert 'id="vs-paper"' not in short_page and "<code data-protocol-change>max_frames</code>" in short_page


def test_a_sequence_boards_figures_draw_that_sequences_numbers(api: Api):
    seed_run(api, "tiny", "dense", {"ate_cm": 1.0, "tracking_ms": 100.0, "acc_cm": 2.0, "comp_ratio": 90.0})
    page = api.client.get("/scenarios/tiny/sequences/plane-b").text
    assert "/scenarios/tiny/figures/acc-comp.svg?sequence=plane-b" in page
    acc = api.client.get("/scenarios/tiny/figures/acc-comp.svg?sequence=plane-b").text
    assert 'data-value="2.01"' in acc  # plane-b's Acc (2.01), where the scenario's figure draws the mean
    bars = api.client.get("/scenarios/tiny/figures/per-sequence.svg?sequence=plane-b").text
    assert "plane-b" in bars and "plane-a" not in bars
    whole = api.client.get("/scenarios/tiny/figures/acc-comp.svg").text
    assert 'data-value="2.00"' in whole and 'data-value="2.01"' not in whole  # the mean, 2.005
    assert api.client.get("/scenarios/tiny/figures/acc-comp.svg?sequence=plane-z").status_code == 404


def test_the_api_csv_latex_and_page_list_a_boards_rows_in_one_order(api: Api):
    """One order everywhere (server.boards.view.row_order): by G, then F in the paper's order, external results
    after the engine's, incomplete rows last; seeded out of that order on purpose."""
    config = lambda f, g: {"field": {"type": f}, "renderer": {"type": g}}  # noqa: E731
    seeded = [
        seed_run(api, "tiny", "tri density", {"ate_cm": 1.0}, config=config("triplane", "sdf_density")),
        seed_run(api, "tiny", "external", {"ate_cm": 1.0}),
        seed_run(
            api,
            "tiny",
            "failed mlp",
            {"ate_cm": 1.0},
            config=config("mlp", "sdf_direct"),
            ended={"plane-a": SequenceStatus.FAILED},
        ),
        seed_run(api, "tiny", "dense density", {"ate_cm": 1.0}, config=config("dense", "sdf_density")),
        seed_run(api, "tiny", "hash direct", {"ate_cm": 1.0}, config=config("hash", "sdf_direct")),
        seed_run(api, "tiny", "mlp direct", {"ate_cm": 1.0}, config=config("mlp", "sdf_direct")),
    ]
    names = ["mlp direct", "hash direct", "dense density", "tri density", "external", "failed mlp"]
    api_order = [r["method_name"] for r in board(api, "tiny")["rows"]]
    assert api_order == names and len(seeded) == len(names)
    csv_order = [
        r["method"] for r in csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv").text))
    ]
    latex = api.client.get("/api/v1/leaderboards/tiny?format=latex").text
    latex_order = sorted(names, key=lambda name: latex.index(f" & {name}"))
    page = api.client.get("/scenarios/tiny").text
    page_order = sorted(names, key=lambda name: page.index(f">{name}</a>"))
    assert csv_order == latex_order == page_order == api_order


def test_a_row_names_the_plugin_versions_its_runs_used_and_other_versions_are_other_rows(api: Api):
    """A plugin's version is part of what a row ran: runs of one config with the same plugin versions repeat
    one row, carrying {key: version}; another version of the plugin is a row of its own, and so is a run whose
    sequences ran different versions (mixed)."""

    def with_plugins(version_a: str, version_b: str) -> dict[str, Provenance]:
        return {
            "plane-a": LAPTOP.model_copy(update={"plugins": {"field:kplanes": version_a}}),
            "plane-b": LAPTOP.model_copy(update={"plugins": {"field:kplanes": version_b}}),
        }

    first = seed_run(api, "tiny", "kp", {"ate_cm": 1.0}, config=DENSE_DIRECT, provenance=with_plugins("0.1.0", "0.1.0"))
    again = seed_run(api, "tiny", "kp", {"ate_cm": 1.2}, config=DENSE_DIRECT, provenance=with_plugins("0.1.0", "0.1.0"))
    newer = seed_run(api, "tiny", "kp", {"ate_cm": 1.4}, config=DENSE_DIRECT, provenance=with_plugins("0.2.0", "0.2.0"))
    mixed = seed_run(api, "tiny", "kp", {"ate_cm": 1.6}, config=DENSE_DIRECT, provenance=with_plugins("0.1.0", "0.2.0"))
    builtin = seed_run(
        api, "tiny", "dense", {"ate_cm": 1.8}, config=DENSE_DIRECT, provenance={"plane-a": LAPTOP, "plane-b": LAPTOP}
    )
    rows = {tuple(r["run_ids"]): r for r in board(api, "tiny")["rows"]}
    assert set(rows) == {(first, again), (newer,), (mixed,), (builtin,)}
    assert rows[(first, again)]["plugins"] == {"field:kplanes": "0.1.0"} and rows[(first, again)]["n"] == 2
    assert rows[(newer,)]["plugins"] == {"field:kplanes": "0.2.0"}
    assert rows[(mixed,)]["plugins"] == {"mixed": "mixed"}
    assert rows[(builtin,)]["plugins"] == {}
    page = api.client.get("/scenarios/tiny").text
    assert page.count('data-plugin="field:kplanes"') == 2 and ">kplanes 0.2.0</span>" in page
    lines = list(csv.DictReader(io.StringIO(api.client.get("/api/v1/leaderboards/tiny?format=csv").text)))
    assert [line["plugins"] for line in lines if line["source"] == "measured"] == [
        "field:kplanes 0.1.0",
        "field:kplanes 0.2.0",
        "mixed mixed",
        "",
    ]


def test_the_board_page_renders_its_ranked_rows_once_per_epoch(api: Api, monkeypatch):
    """The page's table rows are rendered once while the board and the view stay; a finished run moves the
    epoch, and the next page renders them again, the new run among them."""
    from server.routers.pages import boards as pages

    rendered = []
    render_rows = pages._rows_html

    def counted(*args):
        rendered.append(args)
        return render_rows(*args)

    monkeypatch.setattr(pages, "_rows_html", counted)
    seed_run(api, "tiny", "first method", {"ate_cm": 2.0, "acc_cm": 2.0})
    pages_seen = [api.client.get("/scenarios/tiny").text for _ in range(3)]
    assert len(rendered) == 1 and pages_seen[0] == pages_seen[2] and "first method" in pages_seen[0]
    seed_run(api, "tiny", "second method", {"ate_cm": 1.0, "acc_cm": 1.0})
    page = api.client.get("/scenarios/tiny").text
    assert len(rendered) == 2 and "first method" in page and "second method" in page
    api.client.get("/scenarios/tiny?per_sequence=ate_cm")  # another view of the same epoch: its own rows
    assert len(rendered) == 3
