"""Worker pieces on a real (SQLite) database: claim, heartbeat, sweeper, exactly-once results, external runs."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError

from engine.data import open_sequence
from engine.mesh.distance_map import read_distance_map
from engine.metrics.trajectory import write_tum_trajectory
from engine.pipeline import Evaluated
from engine.results import SequenceStatus
from server import lifecycle, models
from server.db import session_scope, utcnow
from server.lifecycle import ClaimLost, RunStatus
from tests.support.service import Api
from worker import pipeline
from worker.sweeper import sweep


def _run(api: Api, run_id: int) -> models.Run:
    with session_scope(api.services.factory) as s:
        return s.get(models.Run, run_id)


def test_only_one_claim_wins_and_cancelled_runs_are_not_claimed(api: Api, tiny_root: Path):
    run_id = api.queue_tiny_run(tiny_root)
    first = lifecycle.claim(api.services.factory, run_id, "w1", lease_s=30)
    second = lifecycle.claim(api.services.factory, run_id, "w2", lease_s=30)
    assert first is not None and second is None
    run = _run(api, run_id)
    assert (run.status, run.worker, run.claim_count, run.claim_token) == ("running", "w1", 1, first.token)
    other = api.queue_tiny_run(tiny_root, method_name="other")
    api.client.post(f"/api/v1/runs/{other}/cancel", headers=api.auth)
    assert lifecycle.claim(api.services.factory, other, "w1", lease_s=30) is None


def test_sweeper_requeues_stale_runs_then_fails_them_at_the_cap(api: Api, tiny_root: Path):
    factory, settings = api.services.factory, api.services.settings  # max_claims = 3
    run_id = api.queue_tiny_run(tiny_root)
    sent: list[int] = []
    for attempt in range(1, settings.max_claims + 1):
        claim = lifecycle.claim(factory, run_id, f"w{attempt}", lease_s=30)
        assert claim is not None
        assert sweep(factory, settings, sent.append).requeued == []  # lease still valid: left alone
        report = sweep(factory, settings, sent.append, now=utcnow() + timedelta(seconds=31))
        # the dead worker's claim is void: its heartbeat fails and it must stop
        assert not lifecycle.extend_lease(factory, claim, 30) and claim.lost.is_set()
        if attempt < settings.max_claims:
            assert report.requeued == [run_id] and report.resent == [run_id]
            assert _run(api, run_id).status == "queued"
    assert report.failed == [run_id]
    run = _run(api, run_id)
    assert run.status == "failed" and "worker lost 3 times (last: w3)" in run.failure_reason
    assert sent == [run_id, run_id]


def test_sweeper_cancels_stale_cancel_requests_and_resends_unsent_runs(api: Api, tiny_root: Path):
    factory, settings = api.services.factory, api.services.settings
    running = api.queue_tiny_run(tiny_root)
    lifecycle.claim(factory, running, "w1", lease_s=30)
    api.client.post(f"/api/v1/runs/{running}/cancel", headers=api.auth)
    assert _run(api, running).status == "running"  # a running run stops between frames
    unsent = api.queue_tiny_run(tiny_root, method_name="lost message")
    with session_scope(factory) as s:
        s.get(models.Run, unsent).enqueued_at = utcnow() - timedelta(seconds=settings.requeue_after_s + 1)
    sent: list[int] = []
    report = sweep(factory, settings, sent.append, now=utcnow() + timedelta(seconds=31))
    assert report.cancelled == [running] and sent == [unsent]
    assert _run(api, running).status == "cancelled"


def test_a_sequence_result_is_stored_once_and_never_by_a_lost_claim(api: Api, tiny_root: Path):
    factory, store = api.services.factory, api.services.store
    run_id = api.queue_tiny_run(tiny_root)
    claim = lifecycle.claim(factory, run_id, "w1", lease_s=30)
    with session_scope(factory) as s:
        seq_id = s.get(models.Run, run_id).submission.scenario.sequences[0].id
    log = store.path(f"runs/{run_id}/plane-a/{claim.token[:12]}/log.txt")
    log.parent.mkdir(parents=True)
    log.write_text("ok\n")
    summary = {"sequence": "plane-a", "status": "succeeded", "ate_cm": 1.0}
    outcome = Evaluated(SequenceStatus.SUCCEEDED, None, summary, {"log": log})
    pipeline.store_sequence_result(factory, store, claim, seq_id, outcome)
    with pytest.raises(IntegrityError):  # the (run, sequence) key refuses a duplicate
        pipeline.store_sequence_result(factory, store, claim, seq_id, outcome)
    sweep(factory, api.services.settings, lambda _: None, now=utcnow() + timedelta(seconds=31))
    new_claim = lifecycle.claim(factory, run_id, "w2", lease_s=30)
    with pytest.raises(ClaimLost):  # the first worker woke up after being swept
        pipeline.store_sequence_result(factory, store, claim, seq_id + 1, outcome)
    assert lifecycle.finish(factory, claim, RunStatus.SUCCEEDED) is None
    with session_scope(factory) as s:
        assert s.scalar(select(func.count()).select_from(models.SequenceResult)) == 1
        assert s.scalar(select(func.count()).select_from(models.Artifact)) == 1
    assert _run(api, run_id).claim_token == new_claim.token


def test_final_status_of_mixed_results():
    def result(status, error=None):
        return models.SequenceResult(status=status, error=error)

    ok, diverged, failed = SequenceStatus.SUCCEEDED, SequenceStatus.DIVERGED, SequenceStatus.FAILED
    assert lifecycle.final_status(["a", "b"], {"a": result(ok), "b": result(ok)}) == (RunStatus.SUCCEEDED, None)
    assert lifecycle.final_status(["a", "b"], {"a": result(ok), "b": result(diverged, "NaN loss")}) == (
        RunStatus.PARTIAL,
        "b: diverged (NaN loss)",
    )
    assert lifecycle.final_status(["a"], {"a": result(failed, "OOM")}) == (RunStatus.FAILED, "a: failed (OOM)")


def test_external_results_are_scored_and_ranked(api: Api, tiny_root: Path, tmp_path: Path):
    """An uploaded mesh + trajectory (here the ground truth itself) runs through the worker to the board."""
    api.register_tiny(tiny_root)
    gt = open_sequence(tiny_root / "plane-a")
    shifted = gt.gt_poses.copy()
    shifted[1::2, 0, 3] += 0.01  # every other pose 1 cm off along x: ATE RMSE 0.5 cm after alignment
    files = {}
    for slug, poses in (("plane-a", gt.gt_poses), ("plane-b", shifted)):
        traj = tmp_path / f"{slug}.txt"
        write_tum_trajectory(traj, poses, np.arange(len(poses), dtype=float))
        files[f"trajectory:{slug}"] = (traj.name, traj.read_bytes())
        files[f"mesh:{slug}"] = ("mesh.ply", (tiny_root / f"{slug}_mesh.ply").read_bytes())
    resp = api.client.post(
        "/api/v1/external-runs", data={"method_name": "GT upload", "scenario": "tiny"}, files=files, headers=api.auth
    )
    assert resp.status_code == 202, resp.text
    run_id = resp.json()["id"]
    status = pipeline.execute_run(api.services.settings, api.services.factory, api.services.manifest, run_id)
    assert status == "succeeded"
    results = {r["sequence"]: r for r in api.client.get(f"/api/v1/runs/{run_id}/results").json()}
    assert results["plane-a"]["metrics"]["ate_cm"] == pytest.approx(0.0, abs=1e-6)
    assert results["plane-b"]["metrics"]["ate_cm"] == pytest.approx(0.5, abs=0.05)
    assert results["plane-a"]["metrics"]["comp_ratio"] > 99.0
    mesh = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-b/mesh")
    assert mesh.status_code == 200 and mesh.content == files["mesh:plane-b"][1]
    # the heat map of the ground truth uploaded as the reconstruction: every vertex on the ground truth
    heat = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/accuracy_map")
    assert heat.status_code == 200
    (tmp_path / "accuracy_map.ply").write_bytes(heat.content)
    assert read_distance_map(tmp_path / "accuracy_map.ply").distances.max() < 1e-4
    board = api.client.get("/api/v1/leaderboards/tiny").json()
    (row,) = board["rows"]
    assert row["kind"] == "external" and row["cells"]["ate_cm"]["value"] == pytest.approx(0.25, abs=0.03)
    assert row["cells"]["ate_cm"]["mark"] == "best"
    # a rerun leaves the board until it finishes, then replaces the old run
    assert (
        pipeline.execute_run(api.services.settings, api.services.factory, api.services.manifest, run_id)
        == "not-claimed"
    )
    rerun = api.client.post(f"/api/v1/runs/{run_id}/rerun", headers=api.auth).json()
    assert api.client.get("/api/v1/leaderboards/tiny").json()["rows"] == []
    pipeline.execute_run(api.services.settings, api.services.factory, api.services.manifest, rerun["id"])
    assert [r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]] == [rerun["id"]]
