"""REST API behaviour on the embedded database: validation, auth, idempotency, cancel/rerun, downloads, limits."""

from __future__ import annotations

from pathlib import Path

from engine.config import preset_config
from engine.metrics.catalog import METRICS
from engine.results import SequenceStatus
from server import models
from server.db import session_scope
from server.lifecycle import RunStatus
from tests.support.service import Api, make_settings

RUN = {"method_name": "dense quick", "scenario": "tiny", "preset": "quick"}


def test_bad_config_gets_422_naming_the_field_and_stores_nothing(api: Api, tiny_root: Path):
    api.register_tiny(tiny_root)
    before = api.counts()
    resp = api.client.post("/api/v1/runs", json={**RUN, "overrides": ["tracking.iters=many"]}, headers=api.auth)
    assert resp.status_code == 422
    assert [d["field"] for d in resp.json()["detail"]] == ["config.tracking.iters"]
    resp = api.client.post(
        "/api/v1/runs", json={**RUN, "preset": None, "config": {"tracking": {"iterz": 3}}}, headers=api.auth
    )
    assert resp.status_code == 422
    detail = resp.json()["detail"][0]
    assert detail["field"] == "config.tracking.iterz" and "valid keys under tracking" in detail["msg"]
    resp = api.client.post("/api/v1/runs", json={**RUN, "method_name": ""}, headers=api.auth)
    assert resp.status_code == 422 and resp.json()["detail"][0]["field"] == "method_name"
    resp = api.client.post("/api/v1/runs", json={**RUN, "preset": "paperz"}, headers=api.auth)
    assert resp.status_code == 422 and resp.json()["detail"][0]["field"] == "preset"
    assert api.counts() == before


def test_unknown_scenario_sequence_or_dataset_get_404_and_store_nothing(api: Api, tiny_root: Path):
    before = api.counts()
    resp = api.client.post("/api/v1/runs", json={**RUN, "scenario": "nowhere"}, headers=api.auth)
    assert resp.status_code == 404 and "unknown scenario 'nowhere'" in resp.json()["detail"]
    # the lab scenario exists, but no Replica root is registered here
    resp = api.client.post("/api/v1/runs", json={**RUN, "scenario": "lab"}, headers=api.auth)
    assert resp.status_code == 404 and "nerfslam datasets register replica" in resp.json()["detail"]
    api.register_tiny(tiny_root)
    after_register = api.counts()
    resp = api.client.post("/api/v1/runs", json={**RUN, "sequences": ["plane-z"]}, headers=api.auth)
    assert resp.status_code == 404 and "no sequence 'plane-z'" in resp.json()["detail"]
    assert api.client.get("/api/v1/leaderboards/nowhere").status_code == 404
    assert api.client.get("/api/v1/leaderboards/tiny/sequences/plane-z").status_code == 404
    assert api.client.get("/api/v1/runs/999").status_code == 404
    assert api.counts() == {**before, "dataset": 1} == after_register


def test_writes_need_a_token_and_admin_writes_an_admin_token(api: Api, tiny_root: Path):
    before = api.counts()
    assert api.client.post("/api/v1/runs", json=RUN).status_code == 401
    resp = api.client.post("/api/v1/runs", json=RUN, headers={"Authorization": "Bearer nsb_not-a-token"})
    assert resp.status_code == 401 and resp.headers["www-authenticate"] == "Bearer"
    resp = api.client.post("/api/v1/datasets", json={"name": "tiny", "root": str(tiny_root)}, headers=api.auth)
    assert resp.status_code == 403
    assert api.client.post("/api/v1/runs/1/cancel").status_code == 401
    assert api.counts() == before
    assert api.client.get("/api/v1/scenarios").status_code == 200  # reads are public


def test_dataset_register_verifies_the_root(api: Api, tmp_path: Path, tiny_root: Path):
    resp = api.client.post(
        "/api/v1/datasets", json={"name": "tiny", "root": str(tmp_path / "missing")}, headers=api.admin
    )
    assert resp.status_code == 422 and resp.json()["detail"][0]["field"] == "root"
    assert "is not a directory" in resp.json()["detail"][0]["msg"]
    resp = api.client.post("/api/v1/datasets", json={"name": "tiny", "root": str(tmp_path)}, headers=api.admin)
    assert resp.status_code == 422 and "holds none of the tiny sequences" in resp.json()["detail"][0]["msg"]
    assert api.counts()["dataset"] == 0
    api.register_tiny(tiny_root)
    tiny = api.client.get("/api/v1/scenarios/tiny").json()
    assert [(q["slug"], q["available"]) for q in tiny["sequences"]] == [("plane-a", True), ("plane-b", True)]
    assert [c["key"] for c in tiny["columns"]][:4] == ["acc_cm", "comp_cm", "comp_ratio", "ate_cm"]
    assert tiny["protocol"] == "symmetric"  # as its manifest says (tests/support/service.py tiny_manifest)
    assert api.client.get("/api/v1/scenarios/lab").json()["protocol"] == "paper"


def test_submit_validate_idempotency(api: Api, tiny_root: Path):
    api.register_tiny(tiny_root)
    resp = api.client.post("/api/v1/runs/validate", json={**RUN, "overrides": ["tracking.iters=3"]})
    assert resp.status_code == 200
    assert resp.json()["config"]["tracking"]["iters"] == 3 and resp.json()["sequences"] == ["plane-a", "plane-b"]
    assert api.counts()["submission"] == 0

    key = {"Idempotency-Key": "abc-1", **api.auth}
    first = api.client.post("/api/v1/runs", json={**RUN, "sequences": ["plane-b"]}, headers=key)
    assert first.status_code == 202, first.text
    run = first.json()
    assert run["status"] == "queued" and first.headers["location"] == f"/api/v1/runs/{run['id']}"
    assert [(q["sequence"], q["status"]) for q in run["sequences"]] == [("plane-b", "pending")]
    again = api.client.post("/api/v1/runs", json={**RUN, "sequences": ["plane-b"]}, headers=key)
    assert again.status_code == 200 and again.json()["id"] == run["id"]
    clash = api.client.post("/api/v1/runs", json=RUN, headers=key)
    assert clash.status_code == 409
    assert api.counts()["submission"] == 1 and api.counts()["run"] == 1
    with session_scope(api.services.factory) as s:
        stored = s.get(models.Run, run["id"])
        # one message per sequence went to the (SQLite) broker after the commit
        assert [(t.sequence.slug, t.enqueued_at is not None) for t in stored.tasks] == [("plane-b", True)]
        assert stored.submission.config["tracking"]["iters"] == preset_config("quick").tracking.iters  # resolved


def test_a_new_runs_response_is_its_view_as_read_back(api: Api, tiny_root: Path):
    """The 202 of a submission is built from the rows its transaction wrote (server.routers.api.runs); it is
    what GET /runs/{id} reads back from the database, for an anonymous and for a public run."""
    api.register_tiny(tiny_root)
    for visibility in ("anonymous", "public"):
        created = api.client.post("/api/v1/runs", json={**RUN, "visibility": visibility}, headers=api.auth)
        assert created.status_code == 202, created.text
        assert created.json()["waiting_for"]  # no worker reads the dataset here: said in both
        assert api.client.get(created.headers["location"], headers=api.auth).json() == created.json()


def test_cancel_and_rerun(api: Api, tiny_root: Path):
    api.register_tiny(tiny_root)
    run = api.client.post("/api/v1/runs", json=RUN, headers=api.auth).json()
    assert api.client.post(f"/api/v1/runs/{run['id']}/rerun", headers=api.auth).status_code == 409  # still queued
    cancelled = api.client.post(f"/api/v1/runs/{run['id']}/cancel", headers=api.auth)
    assert cancelled.status_code == 202 and cancelled.json()["status"] == "cancelled"
    assert api.client.post(f"/api/v1/runs/{run['id']}/cancel", headers=api.auth).status_code == 409
    rerun = api.client.post(f"/api/v1/runs/{run['id']}/rerun", headers=api.auth)
    assert rerun.status_code == 202
    assert rerun.json()["number"] == 2 and rerun.json()["submission_id"] == run["submission_id"]
    old = api.client.get(f"/api/v1/runs/{run['id']}").json()
    assert old["is_current"] is False and old["status"] == "cancelled"
    listing = api.client.get("/api/v1/runs", params={"scenario": "tiny"}).json()
    assert listing["total"] == 2 and [r["id"] for r in listing["items"]] == [rerun.json()["id"], run["id"]]


def _stored_artifact(api: Api, tiny_root: Path) -> int:
    """A run with one mesh artifact on disk, inserted directly."""
    api.register_tiny(tiny_root)
    run_id = api.client.post("/api/v1/runs", json=RUN, headers=api.auth).json()["id"]
    path = api.services.store.path(f"runs/{run_id}/plane-a/x/mesh.ply")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with session_scope(api.services.factory) as s:
        seq = s.get(models.Run, run_id).submission.scenario.sequences[0]
        s.add(
            models.Artifact(
                run_id=run_id,
                sequence_id=seq.id,
                kind="mesh",
                relpath=f"runs/{run_id}/plane-a/x/mesh.ply",
                bytes=path.stat().st_size,
                sha256="0" * 64,
                content_type="application/octet-stream",
            )
        )
    return run_id


def test_artifact_download_by_id_and_traversal_is_404(api: Api, tiny_root: Path):
    run_id = _stored_artifact(api, tiny_root)
    ok = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/mesh")
    assert ok.status_code == 200 and ok.content.startswith(b"ply")
    assert "attachment" in ok.headers["content-disposition"] and ok.headers["x-content-type-options"] == "nosniff"
    (api.services.store.root.parent / "secret.txt").write_text("not yours")
    before = api.counts()
    for path in (
        f"/api/v1/runs/{run_id}/artifacts/%2E%2E/mesh",
        f"/api/v1/runs/{run_id}/artifacts/plane-a/..",
        f"/api/v1/runs/{run_id}/artifacts/..%2F..%2F..%2Fsecret.txt/mesh",
        f"/api/v1/runs/{run_id}/artifacts/plane-a/..%2F..%2Fsecret.txt",
        f"/api/v1/runs/{run_id}/artifacts/plane-a/log",
    ):
        resp = api.client.get(path)
        assert resp.status_code == 404, path
        assert b"not yours" not in resp.content
    assert api.counts() == before


def test_oversized_upload_gets_413_and_stores_nothing(tmp_path: Path, tiny_root: Path):
    from server.db import upgrade_database

    settings = make_settings(tmp_path / "data", max_upload_mb=0.01)  # 10 KiB
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    api.register_tiny(tiny_root)
    before = api.counts()
    files = {"mesh:plane-a": ("m.ply", b"x" * 20_000), "trajectory:plane-a": ("t.txt", b"0 0 0 0 0 0 0 1\n")}
    data = {"method_name": "other slam", "scenario": "tiny", "sequences": "plane-a"}
    resp = api.client.post("/api/v1/external-runs", data=data, files=files, headers=api.auth)
    assert resp.status_code == 413 and "larger than" in resp.json()["detail"]
    assert api.counts() == before
    assert not (api.services.store.root / "uploads").exists() or not any(
        (api.services.store.root / "uploads").iterdir()
    )


# a PLY whose header passes the checks made while it streams (server.uploads.UploadScan): the form's own checks
# come next
PLY_STUB = b"ply\nformat ascii 1.0\nelement vertex 0\nelement face 1\nend_header\n"


def test_external_submission_needs_both_files_per_sequence(api: Api, tiny_root: Path):
    api.register_tiny(tiny_root)
    before = api.counts()
    data = {"method_name": "other slam", "scenario": "tiny", "sequences": "plane-a"}
    resp = api.client.post(
        "/api/v1/external-runs", data=data, files={"mesh:plane-a": ("m.ply", PLY_STUB)}, headers=api.auth
    )
    assert resp.status_code == 422 and [d["field"] for d in resp.json()["detail"]] == ["trajectory:plane-a"]
    resp = api.client.post(
        "/api/v1/external-runs",
        data=data,
        headers=api.auth,
        files={
            "mesh:plane-a": ("m.ply", PLY_STUB),
            "trajectory:plane-a": ("t", b"1"),
            "mesh:plane-b": ("m.ply", PLY_STUB),
        },
    )
    assert resp.status_code == 422 and [d["field"] for d in resp.json()["detail"]] == ["mesh:plane-b"]
    assert api.counts() == before


def test_the_openapi_document_names_the_lifecycle_and_the_summary(api: Api):
    schemas = api.client.get("/api/v1/openapi.json").json()["components"]["schemas"]
    assert schemas["RunStatus"]["enum"] == [s.value for s in RunStatus]
    assert set(schemas["SequenceStatus"]["enum"]) == {s.value for s in SequenceStatus}
    assert set(METRICS) <= set(schemas["SequenceSummary"]["properties"])  # every catalog key, typed
