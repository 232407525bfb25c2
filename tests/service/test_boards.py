"""Boards that say how their numbers were made: the evaluation protocol, extra columns a user switches on,
hardware (filter, group, the mixed-hardware note), trajectory-only scenarios, and CSV cells that a
spreadsheet cannot run as formulas."""

from __future__ import annotations

import csv
import hashlib
import html
import io

import pytest
from sqlalchemy import select

from engine.metrics.catalog import RECONSTRUCTION_KEYS
from engine.provenance import Provenance
from engine.results import SequenceStatus, SequenceSummary
from server import models
from server.db import session_scope, utcnow
from server.leaderboard import csv_cell
from tests.support.service import Api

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
) -> int:
    """A finished engine-less run on every sequence of `scenario`, each sequence with `values` (+ its position
    / 100, so means are known) and its provenance; returns the run id."""
    with session_scope(api.services.factory) as s:
        token = s.scalars(select(models.ApiToken)).first()
        sc = s.scalar(select(models.Scenario).where(models.Scenario.slug == scenario))
        sub = models.Submission(
            scenario=sc,
            token_id=token.id,
            kind="external",
            method_name=name,
            preset=None,
            overrides=[],
            config=None,
            config_sha256=None,
            sequence_slugs=[q.slug for q in sc.sequences],
            request_sha256=hashlib.sha256(name.encode()).hexdigest(),
        )
        s.add(sub)
        run = models.Run(number=1, status="succeeded", started_at=utcnow(), finished_at=utcnow())
        sub.runs.append(run)
        for position, seq in enumerate(sc.sequences):
            summary = SequenceSummary(
                sequence=seq.slug,
                status=SequenceStatus.SUCCEEDED,
                protocol=protocol,
                provenance=(provenance or {}).get(seq.slug),
                **{k: v + position / 100 for k, v in values.items()},
            )
            run.results.append(models.SequenceResult(sequence=seq, status=summary.status, metrics=summary))
        s.flush()
        return run.id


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
    assert rows["second"]["cells"]["rpe_trans_cm"] == {"value": pytest.approx(1.005), "rank": 1, "mark": "best"}
    assert rows["first"]["per_sequence"]["plane-b"]["rpe_trans_cm"] == pytest.approx(5.01)
    # the extra columns' bests leave the paper's superscripts as they are
    assert [r["top_mark"] for r in extra["rows"]] == [r["top_mark"] for r in default["rows"]]
    assert rows["first"]["top_mark"] == 1 and rows["first"]["run_id"] == first
    same = board(api, "tiny", "?extra=rpe_trans_cm,ate_rot_deg&extra=rpe_rot_deg&extra=ate_cm")
    assert [c["key"] for c in same["columns"]] == keys  # a layout key asked again is not doubled
    csv_head = api.client.get("/api/v1/leaderboards/tiny?format=csv&extra=rpe_rot_deg").text.splitlines()[0]
    assert csv_head.endswith("mapping_ms,rpe_rot_deg,top_mark,protocol,hardware,submitter,authors,paper_url,code_url")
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
    assert rows[better]["cells"]["ate_cm"] == {"value": pytest.approx(2.01), "rank": 1, "mark": "best"}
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
