"""The artifact store behind fsspec, on a real S3-speaking server on loopback (moto in server mode): a worker
process writes a run's artifacts to s3://..., the API streams the same bytes back (or redirects to a presigned
URL where asked), and the pages and the log read them through a local copy on a host that never had them."""

from __future__ import annotations

import hashlib
import shutil
import socket
import time
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from server.db import upgrade_database
from server.embedded import start_worker, stop_workers
from tests.support.service import TINY_ENGINE, Api, make_settings

BUCKET = "nsb-artifacts"


@pytest.fixture
def s3_endpoint():
    """moto's S3 server on a free loopback port, for this test only."""
    from moto.server import ThreadedMotoServer

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    try:
        yield f"http://127.0.0.1:{port}"
    finally:
        server.stop()


@pytest.mark.slow
def test_a_run_stored_on_s3_downloads_with_the_same_bytes(s3_endpoint, tiny_root: Path, tmp_path: Path):
    import boto3
    import s3fs

    options = {
        "key": "testing",
        "secret": "testing",
        "client_kwargs": {"endpoint_url": s3_endpoint, "region_name": "us-east-1"},
    }
    boto3.client(
        "s3",
        endpoint_url=s3_endpoint,
        region_name="us-east-1",
        aws_access_key_id="testing",
        aws_secret_access_key="testing",
    ).create_bucket(Bucket=BUCKET)
    s3 = s3fs.S3FileSystem(**options)
    settings = make_settings(
        tmp_path / "data", artifact_store=f"s3://{BUCKET}/lab", artifact_store_options=options, eval_samples=20_000
    )
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    with TestClient(api.app):
        run_id = api.queue_tiny_run(tiny_root, sequences=["plane-a"], overrides=TINY_ENGINE)
        worker = start_worker(settings, log_file=tmp_path / "worker.log", name="s3")
        try:
            deadline = time.monotonic() + 600
            while (run := api.client.get(f"/api/v1/runs/{run_id}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline and worker.poll() is None, (tmp_path / "worker.log").read_text()
                time.sleep(0.5)
        finally:
            stop_workers([worker])
    assert run["status"] == "succeeded", (tmp_path / "worker.log").read_text()[-3000:]
    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    artifacts = {a["kind"]: a for a in result["artifacts"]}
    assert {"mesh", "metrics", "trajectory_tum", "log"} <= artifacts.keys()
    keys = s3.find(f"{BUCKET}/lab/runs/{run_id}/plane-a")
    assert {Path(k).name for k in keys} >= {"mesh.ply", "metrics.json", "log.txt"}
    shutil.rmtree(settings.artifact_root / "runs")  # the API as on another host: nothing of the run on its disk
    mesh_key = next(k for k in keys if k.endswith("/mesh.ply"))
    in_s3 = s3.cat_file(mesh_key)
    assert hashlib.sha256(in_s3).hexdigest() == artifacts["mesh"]["sha256"]
    streamed = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/mesh")
    assert streamed.status_code == 200 and streamed.content == in_s3 and in_s3.startswith(b"ply")
    assert streamed.headers["content-disposition"] == f'attachment; filename="run{run_id}-plane-a-mesh.ply"'
    log = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/log", headers=api.auth)
    assert log.status_code == 200 and str(settings.data_dir.resolve()) not in log.text  # fetched, then redacted
    assert api.client.get(f"/runs/{run_id}/sequences/plane-a/mesh.ply").status_code == 200  # the mesh viewer
    signing = Api(settings.model_copy(update={"artifact_signed_url_s": 60}))
    redirect = signing.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/mesh", follow_redirects=False)
    assert redirect.status_code == 307 and redirect.headers["location"].startswith(s3_endpoint)
    assert httpx.get(redirect.headers["location"]).content == in_s3  # the presigned URL, straight from S3
    s3.rm(mesh_key)
    gone = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/mesh")
    assert gone.status_code == 404 and "missing from the artifact store" in gone.json()["detail"]
