"""Worker pieces on a real (SQLite) database: claim, heartbeat, sweeper, exactly-once results, external runs."""

from __future__ import annotations

from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
from sqlalchemy import func, select, update
from sqlalchemy.exc import IntegrityError

from engine.data import open_sequence
from engine.mesh.distance_map import read_distance_map
from engine.metrics.trajectory import write_tum_trajectory
from engine.pipeline import Evaluated
from engine.results import SequenceStatus
from server import lifecycle, models
from server.db import session_scope, utcnow
from server.lifecycle import ClaimLost, RunStatus
from tests.support.service import TINY_ENGINE, Api
from worker import pipeline
from server.sweeper import sweep


def _run(api: Api, run_id: int) -> models.Run:
    with session_scope(api.services.factory) as s:
        return s.get(models.Run, run_id)


def _task(api: Api, run_id: int, sequence: str) -> models.SequenceTask:
    with session_scope(api.services.factory) as s:
        return s.scalar(
            select(models.SequenceTask)
            .join(models.SequenceTask.sequence)
            .where(models.SequenceTask.run_id == run_id, models.Sequence.slug == sequence)
        )


def test_only_one_claim_per_sequence_wins_and_cancelled_runs_are_not_claimed(api: Api, tiny_root: Path):
    factory = api.services.factory
    run_id = api.queue_tiny_run(tiny_root)
    first = lifecycle.claim(factory, run_id, "plane-a", "w1", lease_s=30)
    second = lifecycle.claim(factory, run_id, "plane-a", "w2", lease_s=30)
    other_sequence = lifecycle.claim(factory, run_id, "plane-b", "w2", lease_s=30)  # the fan-out: a second worker
    assert first is not None and second is None and other_sequence is not None
    task = _task(api, run_id, "plane-a")
    assert (task.status, task.worker, task.claim_count, task.claim_token) == ("running", "w1", 1, first.token)
    assert _task(api, run_id, "plane-b").worker == "w2"
    run = _run(api, run_id)
    assert (run.status, run.claim_count) == ("running", 2)
    other = api.queue_tiny_run(tiny_root, method_name="other")
    api.client.post(f"/api/v1/runs/{other}/cancel", headers=api.auth)
    assert lifecycle.claim(factory, other, "plane-a", "w1", lease_s=30) is None
    assert lifecycle.claim(factory, run_id, "plane-c", "w1", lease_s=30) is None  # no such sequence in the run
    # a message names its task: claimed by its key, and never a task of another run
    third = api.queue_tiny_run(tiny_root, method_name="third")
    with session_scope(factory) as s:
        (slug, task_id), _ = lifecycle.to_send(s, third)
        assert lifecycle.to_send(s, third, ["plane-b"])[0][0] == "plane-b"
    assert lifecycle.claim(factory, run_id, slug, "w1", lease_s=30, task_id=task_id) is None
    by_key = lifecycle.claim(factory, third, slug, "w1", lease_s=30, task_id=task_id)
    assert by_key is not None and (by_key.task_id, by_key.sequence) == (task_id, "plane-a")


def test_sweeper_requeues_stale_sequences_then_fails_them_at_the_cap(api: Api, tiny_root: Path):
    factory, settings = api.services.factory, api.services.settings  # max_claims = 3
    run_id = api.queue_tiny_run(tiny_root, sequences=["plane-a"])
    sent: list[tuple[int, list[str]]] = []
    send = lambda run, sequences: sent.append((run, sequences))  # noqa: E731
    for attempt in range(1, settings.max_claims + 1):
        claim = lifecycle.claim(factory, run_id, "plane-a", f"w{attempt}", lease_s=30)
        assert claim is not None
        assert sweep(factory, settings, send).requeued == []  # lease still valid: left alone
        report = sweep(factory, settings, send, now=utcnow() + timedelta(seconds=31))
        # the dead worker's claim is void: its heartbeat fails and it must stop
        assert not lifecycle.extend_lease(factory, claim, 30) and claim.lost.is_set()
        if attempt < settings.max_claims:
            assert report.requeued == [(run_id, "plane-a")] and report.resent == [(run_id, "plane-a")]
            assert _task(api, run_id, "plane-a").status == "queued" and _run(api, run_id).status == "running"
    assert report.failed == [(run_id, "plane-a")]
    run = _run(api, run_id)  # its only sequence failed at the cap: the run is settled
    assert run.status == "failed" and "plane-a: failed (worker lost 3 times (last: w3)" in run.failure_reason
    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    assert result["status"] == "failed" and result["metrics"]["error"].startswith("worker lost 3 times")
    assert sent == [(run_id, ["plane-a"]), (run_id, ["plane-a"])] and run.claim_count == 3


def test_sweeper_cancels_stale_cancel_requests_and_resends_unsent_sequences(api: Api, tiny_root: Path):
    factory, settings = api.services.factory, api.services.settings
    running = api.queue_tiny_run(tiny_root)
    lifecycle.claim(factory, running, "plane-a", "w1", lease_s=30)
    api.client.post(f"/api/v1/runs/{running}/cancel", headers=api.auth)
    assert _run(api, running).status == "running"  # its running sequence stops between frames
    assert _task(api, running, "plane-b").status == "cancelled"  # its queued one is cancelled at once
    unsent = api.queue_tiny_run(tiny_root, method_name="lost message")
    with session_scope(factory) as s:
        s.execute(
            update(models.SequenceTask)
            .where(models.SequenceTask.run_id == unsent)
            .values(enqueued_at=utcnow() - timedelta(seconds=settings.requeue_after_s + 1))
        )
    sent: list[tuple[int, list[str]]] = []
    report = sweep(factory, settings, lambda r, q: sent.append((r, q)), now=utcnow() + timedelta(seconds=31))
    assert report.cancelled == [(running, "plane-a")] and sent == [(unsent, ["plane-a", "plane-b"])]
    assert _run(api, running).status == "cancelled"


def test_a_sequence_result_is_stored_once_and_never_by_a_lost_claim(api: Api, tiny_root: Path):
    factory, store = api.services.factory, api.services.store
    run_id = api.queue_tiny_run(tiny_root)
    claim = lifecycle.claim(factory, run_id, "plane-a", "w1", lease_s=30)
    log = store.path(f"runs/{run_id}/plane-a/{claim.token[:12]}/log.txt")
    log.parent.mkdir(parents=True)
    log.write_text("ok\n")
    summary = {"sequence": "plane-a", "status": "succeeded", "ate_cm": 1.0}
    outcome = Evaluated(SequenceStatus.SUCCEEDED, None, summary, {"log": log})
    assert pipeline.store_sequence_result(factory, store, claim, outcome) is None  # plane-b is still queued
    with pytest.raises(ClaimLost):  # the task is done: the claim cannot store it again
        pipeline.store_sequence_result(factory, store, claim, outcome)
    late = lifecycle.claim(factory, run_id, "plane-b", "w1", lease_s=30)
    sweep(factory, api.services.settings, lambda *_: None, now=utcnow() + timedelta(seconds=31))
    new_claim = lifecycle.claim(factory, run_id, "plane-b", "w2", lease_s=30)
    other = Evaluated(SequenceStatus.SUCCEEDED, None, {**summary, "sequence": "plane-b"}, {})
    with pytest.raises(ClaimLost):  # the first worker woke up after being swept
        pipeline.store_sequence_result(factory, store, late, other)
    with session_scope(factory) as s:
        assert s.scalar(select(func.count()).select_from(models.SequenceResult)) == 1
        assert s.scalar(select(func.count()).select_from(models.Artifact)) == 1
    duplicate = lifecycle.failed_summary("plane-a", "again")
    # the (run, sequence) key refuses a duplicate however it is written
    with pytest.raises(IntegrityError), session_scope(factory) as s:
        s.add(models.SequenceResult(run_id=run_id, sequence_id=claim.sequence_id, status="failed", metrics=duplicate))
    assert _task(api, run_id, "plane-b").claim_token == new_claim.token
    # the new holder stores plane-b, the run's last sequence: that transaction finishes the run
    assert pipeline.store_sequence_result(factory, store, new_claim, other) == RunStatus.SUCCEEDED
    assert _run(api, run_id).status == "succeeded"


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
    svc = api.services  # a redelivered message of a finished run is acknowledged and changes nothing
    assert pipeline.execute_sequence(svc.settings, svc.factory, svc.manifest, run_id, "plane-a") == "not-claimed"
    rerun = api.client.post(f"/api/v1/runs/{run_id}/rerun", headers=api.auth).json()
    assert api.client.get("/api/v1/leaderboards/tiny").json()["rows"] == []
    pipeline.execute_run(api.services.settings, api.services.factory, api.services.manifest, rerun["id"])
    assert [r["run_id"] for r in api.client.get("/api/v1/leaderboards/tiny").json()["rows"]] == [rerun["id"]]


def test_a_submitted_config_is_validated_once_and_its_workers_trust_it(api: Api, tiny_root: Path, monkeypatch):
    """The config is validated when it is submitted and never again: the budget, plugin and track checks take the
    validated model, and each sequence's worker rebuilds it from the stored JSON in its format version
    (engine.config.trusted_config). The track's own reference config (engine.protocol) is another config."""
    import engine.config
    import engine.protocol

    validated: list[dict] = []
    references: list[str] = []
    adapter = engine.config._CONFIG_ADAPTER  # every validation of an experiment config, wherever it is called from
    real_validate, real_reference = adapter.validate_python, engine.protocol.track_reference

    def counting_validate(data, *args, **kwargs):
        validated.append(data)
        return real_validate(data, *args, **kwargs)

    def counting_reference(config, preset, overrides=()):
        references.append(preset)
        return real_reference(config, preset, overrides)

    monkeypatch.setattr(adapter, "validate_python", counting_validate)
    monkeypatch.setattr(engine.protocol, "track_reference", counting_reference)
    run_id = api.queue_tiny_run(tiny_root, overrides=[*TINY_ENGINE, "tracking.iters=2"], track="tiny")
    assert len(references) == 1
    assert len(validated) == 1 + len(references)
    with session_scope(api.services.factory) as s:
        submission = s.get_one(models.Run, run_id).submission
        stored, version = submission.config, submission.config_version
    assert version == engine.config.CONFIG_VERSION
    assert validated[0]["tracking"]["iters"] == 2 and stored["tracking"]["iters"] == 2

    svc = api.services
    assert pipeline.execute_run(svc.settings, svc.factory, svc.manifest, run_id) == "succeeded"
    assert len(validated) == 1 + len(references)  # two sequences ran, neither validated the config again
    results = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    assert [r["status"] for r in results] == ["succeeded", "succeeded"]
    assert all(np.isfinite(r["metrics"]["ate_cm"]) for r in results)


def test_a_stored_config_of_another_format_version_fails_its_run_with_the_reason(api: Api, tiny_root: Path):
    """A worker whose engine reads another config format fails the sequence, naming both versions and the fix,
    instead of running a config it did not check."""
    run_id = api.queue_tiny_run(tiny_root, overrides=TINY_ENGINE, track="tiny", sequences=["plane-a"])
    with session_scope(api.services.factory) as s:
        s.get_one(models.Run, run_id).submission.config_version = 0
    svc = api.services
    assert pipeline.execute_run(svc.settings, svc.factory, svc.manifest, run_id) == "failed"
    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    assert result["status"] == "failed"
    from engine.config import CONFIG_VERSION

    assert f"format version 0, this engine reads version {CONFIG_VERSION}" in result["error"]
    assert "submit the run again" in result["error"]
