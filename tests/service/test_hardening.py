"""Issue 21: every bad request gets a clear 4xx over real HTTP and stores nothing, nothing leaks, no body
escapes its limit. The app runs under uvicorn on loopback; after each refused request the rows and the upload
folder are as before and the log holds no traceback."""

from __future__ import annotations

import io
import json
import logging
import socket
import time
import zipfile
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import trimesh

from server import models
from worker import pipeline
from server.db import session_scope, upgrade_database
from tests.support.live import Live, serve, served
from tests.support.service import FRAMES, Api, make_settings

RUN = {"method_name": "dense quick", "scenario": "tiny", "preset": "quick"}


@pytest.fixture
def live(settings, tiny_root: Path) -> Iterator[Live]:
    yield from served(settings, tiny_root)


@pytest.fixture(autouse=True)
def no_traceback(caplog):
    """Every test here: nothing logged a traceback (or an error) while it ran."""
    caplog.set_level(logging.INFO)
    yield
    bad = [r for r in caplog.records if r.exc_info or r.levelno >= logging.ERROR or "Traceback" in r.getMessage()]
    assert not bad, [r.getMessage()[:300] for r in bad]


def refused(live: Live, method: str, path: str, status: int, says: str, **kwargs) -> httpx.Response:
    """Send a request that must be refused with `status` and a detail containing `says`, changing nothing."""
    before = live.state()
    resp = live.http.request(method, path, **kwargs)
    assert resp.status_code == status, resp.text[:500]
    assert says in json.dumps(resp.json()), resp.text[:500]
    assert "Traceback" not in resp.text and str(live.api.services.store.root) not in resp.text
    assert live.state() == before
    return resp


# ------------------------------------------------------------------------------- item 1: owner checks


@pytest.mark.services
def test_only_the_owner_or_an_admin_cancels_or_reruns_a_run_and_each_act_is_recorded(live_pg: Live):
    live = live_pg
    run = live.http.post("/api/v1/runs", json=RUN, headers=live.auth).json()
    for action in ("cancel", "rerun"):
        refused(live, "POST", f"/api/v1/runs/{run['id']}/{action}", 403, "only its owner", headers=live.other)
    refused(live, "POST", "/api/v1/runs/999999/cancel", 404, "no run 999999", headers=live.auth)
    assert live.http.get(f"/api/v1/runs/{run['id']}").json()["status"] == "queued"

    cancelled = live.http.post(f"/api/v1/runs/{run['id']}/cancel", headers=live.auth)  # the owner
    assert cancelled.status_code == 202 and cancelled.json()["status"] == "cancelled"
    rerun = live.http.post(f"/api/v1/runs/{run['id']}/rerun", headers=live.admin)  # an admin, on another's run
    assert rerun.status_code == 202
    refused(live, "POST", f"/api/v1/runs/{rerun.json()['id']}/cancel", 403, "only its owner", headers=live.other)

    shown = live.http.get(f"/api/v1/runs/{run['id']}").json()["actions"]
    assert [(a["action"], a["by_admin"]) for a in shown] == [("cancel", False), ("rerun", True)]
    with session_scope(live.api.services.factory) as s:
        acts = s.query(models.RunAction).order_by(models.RunAction.id).all()
        names = {t.id: t.name for t in s.query(models.ApiToken)}
        assert [(a.run_id, names[a.token_id], a.action) for a in acts] == [
            (run["id"], "tester", "cancel"),
            (run["id"], "admin", "rerun"),
        ]
        assert all(a.at is not None for a in acts)


# -------------------------------------------------------------------- items 2 and 9: body limits, auth first


def _chunks(total: int, size: int = 64 * 1024) -> Iterator[bytes]:
    sent = 0
    yield b'{"method_name": "x", "scenario": "tiny", "preset": "quick", "overrides": ["a='
    while sent < total:
        yield b"x" * size
        sent += size
    yield b'"]}'


def test_a_chunked_body_over_the_limit_gets_413_and_stores_nothing(live: Live):
    # no Content-Length: httpx sends a generator with Transfer-Encoding: chunked
    resp = refused(
        live,
        "POST",
        "/api/v1/runs",
        413,
        "request body larger than",
        content=_chunks(2 << 20),
        headers={**live.auth, "Content-Type": "application/json"},
    )
    assert "content-length" not in resp.request.headers
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        413,
        "request body larger than",
        content=_chunks(2 << 20),
        headers={"Content-Type": "application/json"},
    )
    assert live.http.get("/api/v1/runs").json()["total"] == 0


def test_an_under_declared_body_is_read_only_to_its_declared_length(live: Live):
    """A Content-Length smaller than what follows: the server reads the declared bytes only (the rest is not
    a body), so nothing past the limit is ever read into the app."""
    body = json.dumps({**RUN, "description": "y" * 400_000}).encode()
    with socket.create_connection(("127.0.0.1", int(live.base.rsplit(":", 1)[1]))) as sock:
        sock.sendall(
            b"POST /api/v1/runs HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nConnection: close\r\n"
            + f"Authorization: {live.auth['Authorization']}\r\nContent-Length: 100\r\n\r\n".encode()
            + body
        )
        reply = b""
        try:
            while chunk := sock.recv(65536):
                reply += chunk
        except ConnectionResetError:  # the bytes past the declared length are a bad next request: dropped
            pass
    assert reply.startswith(b"HTTP/1.1 4")  # the 100 declared bytes are not JSON: 422, never a 202
    assert live.api.counts()["submission"] == 0


def test_writes_check_the_token_before_reading_the_body(live: Live):
    huge = _chunks(50 << 20)  # 50 MB that must not be read: the 401 comes first
    started = time.monotonic()
    refused(
        live,
        "POST",
        "/api/v1/runs",
        401,
        "Authorization: Bearer",
        content=huge,
        headers={"Content-Type": "application/json"},
    )
    refused(
        live,
        "POST",
        "/api/v1/external-runs",
        401,
        "unknown token",
        files={"mesh:plane-a": ("m.ply", io.BytesIO(b"x" * (1 << 20)))},
        headers={"Authorization": "Bearer nsb_x"},
    )
    assert time.monotonic() - started < 20
    # /runs/validate needs no token; its multipart body still gets the JSON limit, not the upload limit
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        413,
        "request body larger than",
        files={"f": ("f", io.BytesIO(b"x" * (1 << 20)))},
    )


def test_a_long_override_is_refused_naming_it(live: Live):
    body = {**RUN, "overrides": ["tracking.iters=" + "9" * 600]}
    refused(live, "POST", "/api/v1/runs", 422, "overrides.0", json=body, headers=live.auth)


# ------------------------------------------------------------------------- item 3: no server files by path


def test_a_config_may_not_name_a_server_file(live: Live):
    overrides = ["poses.source=file", "poses.path=/etc/shadow"]
    resp = refused(
        live,
        "POST",
        "/api/v1/runs",
        422,
        "config.poses.source",
        json={**RUN, "overrides": overrides},
        headers=live.auth,
    )
    assert {d["field"] for d in resp.json()["detail"]} == {"config.poses.source", "config.poses.path"}
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "reads a trajectory from the server",
        json={**RUN, "overrides": overrides},
    )


# ------------------------------------------------------------------------------------ item 4: deep nesting


def test_deeply_nested_json_gets_422_without_a_traceback(live: Live):
    deep = "{}"
    for _ in range(300):
        deep = '{"a": ' + deep + "}"
    body = '{"method_name": "m", "scenario": "tiny", "config": ' + deep + "}"
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "nests deeper than 32",
        content=body,
        headers={"Content-Type": "application/json"},
    )
    refused(
        live,
        "POST",
        "/api/v1/runs",
        422,
        "nests deeper than 32",
        content=body,
        headers={**live.auth, "Content-Type": "application/json"},
    )
    refused(live, "POST", "/api/v1/runs/validate", 422, "overrides", json={**RUN, "overrides": ["a=" + "[" * 300]})


# ------------------------------------------------------------------------------------- item 5: huge ids


@pytest.mark.services
@pytest.mark.parametrize(
    "path",
    [
        "/api/v1/runs/9223372036854775808",
        "/api/v1/runs/9223372036854775808/results",
        "/api/v1/runs/2147483648/artifacts/plane-a/mesh",
        "/api/v1/runs?offset=9223372036854775808",
    ],
)
def test_ids_and_offsets_beyond_the_columns_get_422(live_pg: Live, path: str):
    refused(live_pg, "GET", path, 422, "less than or equal to 2147483647")


@pytest.mark.services
def test_huge_page_numbers_and_ids_on_pages_get_the_error_page(live_pg: Live):
    for path in ("/runs?page=9223372036854775808", "/runs/9223372036854775808"):
        resp = live_pg.http.get(path)
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("text/html"), path
    refused(live_pg, "POST", "/api/v1/runs/9223372036854775808/cancel", 422, "less than", headers=live_pg.auth)


# -------------------------------------------------------------------------- items 6 and 8: external uploads


def _mesh_ply() -> bytes:
    return trimesh.creation.box().export(file_type="ply")


def _trajectory(rows: int = FRAMES, fields: int = 8, bad: str | None = None) -> bytes:
    lines = []
    for i in range(rows):
        row = [str(i), f"{0.02 * i}", "0", "0", "0", "0", "0", "1"] + ["0"] * (fields - 8)
        lines.append(" ".join(row[:fields]))
    if bad is not None:
        lines[1] = bad
    return ("\n".join(lines) + "\n").encode()


def _zip_bomb() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("mesh.ply", b"\0" * (20 << 20))
    return buf.getvalue()


EXTERNAL = {"method_name": "other slam", "scenario": "tiny", "sequences": "plane-a"}


@pytest.mark.parametrize(
    ("field", "content", "says"),
    [
        ("mesh:plane-a", _zip_bomb(), "is a zip archive"),
        ("mesh:plane-a", b"\x1f\x8b\x08\x00" + b"\0" * 64, "is a gzip stream"),
        ("mesh:plane-a", b"", "is empty"),
        ("mesh:plane-a", b"hello, this is text\n", "neither a PLY nor an OBJ"),
        (
            "mesh:plane-a",
            b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
            b"nan 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
            "NaN or infinite",
        ),
        ("mesh:plane-a", b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "holds no triangles"),
        ("trajectory:plane-a", _trajectory(bad="1 nan 0 0 0 0 0 1"), "pose row 2 has a NaN"),
        ("trajectory:plane-a", _trajectory(bad="1 0 0 0 0 0 1"), "7 values, but earlier lines have 8"),
        ("trajectory:plane-a", _trajectory(rows=1), "at least 3"),
        ("trajectory:plane-a", _trajectory(rows=FRAMES + 5), "does not match the sequence's 8 frames"),
        ("trajectory:plane-a", b"", "holds no poses"),
    ],
)
def test_bad_external_files_get_422_naming_the_file(live: Live, field: str, content: bytes, says: str):
    files = {"mesh:plane-a": ("m.ply", _mesh_ply()), "trajectory:plane-a": ("t.txt", _trajectory())}
    files[field] = ("upload", content)
    resp = refused(live, "POST", "/api/v1/external-runs", 422, says, data=EXTERNAL, files=files, headers=live.auth)
    assert [d["field"] for d in resp.json()["detail"]] == [field]


def test_good_external_files_are_accepted_and_an_obj_mesh_is_kept_as_ply(live: Live):
    obj = trimesh.creation.box().export(file_type="obj").encode()
    files = {"mesh:plane-a": ("m.obj", obj), "trajectory:plane-a": ("t.txt", _trajectory())}
    resp = live.http.post("/api/v1/external-runs", data=EXTERNAL, files=files, headers=live.auth)
    assert resp.status_code == 202, resp.text
    assert not list(live.api.services.store.root.rglob("mesh.obj"))
    with session_scope(live.api.services.factory) as s:
        assert sorted(f.relpath.rsplit("/", 1)[1] for f in s.query(models.SubmissionFile)) == [
            "mesh.ply",
            "trajectory.txt",
        ]


@pytest.mark.services
@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("method_name", "m" * 201, "at most 200 characters"),
        ("description", "d" * 5001, "at most 5000 characters"),
        ("method_name", "   ", "required"),
        ("method_name", "a\x00b", "control or bidirectional"),
        ("method_name", "abc\u202edcba", "control or bidirectional"),
        ("colour", "red", "unknown field"),
    ],
)
def test_external_text_fields_have_limits(live_pg: Live, field: str, value: str, says: str):
    files = {"mesh:plane-a": ("m.ply", _mesh_ply()), "trajectory:plane-a": ("t.txt", _trajectory())}
    resp = refused(
        live_pg,
        "POST",
        "/api/v1/external-runs",
        422,
        says,
        data={**EXTERNAL, field: value},
        files=files,
        headers=live_pg.auth,
    )
    assert [d["field"] for d in resp.json()["detail"]] == [field]


@pytest.mark.services
@pytest.mark.parametrize("field", ["method_name", "description"])
def test_an_external_text_part_past_64_kib_is_refused_while_it_is_parsed_naming_the_field(live_pg: Live, field: str):
    files = {"mesh:plane-a": ("m.ply", _mesh_ply()), "trajectory:plane-a": ("t.txt", _trajectory())}
    resp = refused(
        live_pg,
        "POST",
        "/api/v1/external-runs",
        422,
        "(this part is over 65536 bytes)",
        data={**EXTERNAL, field: "m" * 900_000},
        files=files,
        headers=live_pg.auth,
    )
    [entry] = resp.json()["detail"]
    assert entry["field"] == field and entry["msg"].startswith("at most ") and entry["type"] == "string_too_long"


@pytest.mark.services
def test_an_external_run_that_is_not_a_multipart_form_is_a_400_naming_the_body(live_pg: Live):
    refused(
        live_pg,
        "POST",
        "/api/v1/external-runs",
        400,
        "body: the body must be multipart/form-data",
        data=EXTERNAL,
        headers=live_pg.auth,
    )


@pytest.mark.services
@pytest.mark.parametrize(
    ("field", "value", "says"),
    [
        ("method_name", "m" * 201, "at most 200 characters"),
        ("method_name", "a\x00b", "control or bidirectional"),
        ("method_name", "\u202eabc", "control or bidirectional"),
        ("method_name", " \t ", "must not be blank"),
        ("description", "d" * 5001, "at most 5000 characters"),
        ("seed", None, "config.seed"),
    ],
)
def test_engine_submission_text_fields_have_limits(live_pg: Live, field: str, value, says: str):
    body = {**RUN, field: value} if field != "seed" else {**RUN, "overrides": [f"seed={2**32}"]}
    resp = refused(live_pg, "POST", "/api/v1/runs", 422, says, json=body, headers=live_pg.auth)
    assert resp.json()["detail"][0]["field"] in (field, "config.seed")


def test_infinite_numbers_in_a_config_get_422(live: Live):
    body = (
        '{"method_name": "m", "scenario": "tiny", "preset": "quick", "config": null, "overrides": ["mapping.lr=inf"]}'
    )
    refused(
        live,
        "POST",
        "/api/v1/runs/validate",
        422,
        "config.mapping.lr",
        content=body,
        headers={"Content-Type": "application/json"},
    )


def test_a_scenario_without_a_ground_truth_mesh_takes_a_trajectory_alone(tmp_path: Path, tiny_root: Path):
    manifest = json.loads((make_settings(tmp_path / "probe").scenarios_file or Path()).read_text())
    manifest["scenarios"][0].update(slug="tiny-nomesh", ground_truth_mesh=False)
    extra = tmp_path / "nomesh.json"
    extra.write_text(json.dumps(manifest))
    settings = make_settings(tmp_path / "data")
    settings = settings.model_copy(update={"scenarios_file": extra})
    upgrade_database(settings.resolved_database_url)
    for live in served(settings, tiny_root):
        data = {**EXTERNAL, "scenario": "tiny-nomesh"}
        resp = live.http.post(
            "/api/v1/external-runs", data=data, files={"trajectory:plane-a": ("t", _trajectory())}, headers=live.auth
        )
        assert resp.status_code == 202, resp.text
        refused(
            live,
            "POST",
            "/api/v1/external-runs",
            422,
            "trajectory:plane-a",
            data=data,
            files={"mesh:plane-a": ("m.ply", _mesh_ply())},
            headers=live.auth,
        )
        with session_scope(live.api.services.factory) as s:
            assert [f.kind for f in s.query(models.SubmissionFile)] == ["trajectory"]
        svc = live.api.services
        # the worker scores the trajectory alone (engine.pipeline.evaluate_external with mesh=None)
        assert pipeline.execute_run(svc.settings, svc.factory, svc.manifest, resp.json()["id"]) == "succeeded"
        (result,) = live.http.get(f"/api/v1/runs/{resp.json()['id']}/results").json()
        assert result["metrics"]["ate_cm"] is not None and result["metrics"]["acc_cm"] is None


# --------------------------------------------------------------------------- item 10: what a config allocates


@pytest.mark.parametrize(
    ("overrides", "field", "says"),
    [
        (["mesh_voxel_m=0.000000001"], "config.mesh_voxel_m", "points over this scene's box"),
        (["field.fine_cell_m=0.000000001"], "config.field.fine_cell_m", "cells over this scene's box"),
        (["field.fine_cell_m=0.002"], "config.field.fine_cell_m", "with gradients and Adam moments"),
    ],
)
def test_a_config_past_the_memory_budget_gets_422_naming_key_memory_and_limit(
    live: Live, overrides: list[str], field: str, says: str
):
    body = {**RUN, "overrides": ["bound=[[0, 4], [0, 4], [0, 4]]", *overrides]}
    for path, headers in (("/api/v1/runs/validate", {}), ("/api/v1/runs", live.auth)):
        resp = refused(live, "POST", path, 422, says, json=body, headers=headers)
        [entry, *_] = resp.json()["detail"]
        assert entry["field"] == field and "GB" in entry["msg"] and "above the limit of 8 GB" in entry["msg"]
    fits = {**RUN, "overrides": ["bound=[[0, 4], [0, 4], [0, 4]]"]}
    assert live.http.post("/api/v1/runs/validate", json=fits).status_code == 200


def test_a_synthetic_scenario_is_budgeted_by_its_largest_room_before_it_is_generated(live: Live):
    """demo-lab has no published box and no sequence on disk yet: the budget uses the generator's largest room."""
    body = {**RUN, "scenario": "demo-lab", "overrides": ["field.type=dense", "field.fine_cell_m=0.002"]}
    for path, headers in (("/api/v1/runs/validate", {}), ("/api/v1/runs", live.auth)):
        resp = refused(live, "POST", path, 422, "with gradients and Adam moments", json=body, headers=headers)
        [entry, *_] = resp.json()["detail"]
        assert entry["field"] == "config.field.fine_cell_m" and "(sequence room-a;" in entry["msg"]
    assert not (live.api.services.settings.generated_root / "demo-lab").exists()
    fits = {**RUN, "scenario": "demo-lab", "overrides": ["field.type=dense"]}
    assert live.http.post("/api/v1/runs/validate", json=fits).status_code == 200


# ------------------------------------------------------------------ item 7: logs for the owner, paths relative


def _failed_with_log(live: Live) -> tuple[int, Path]:
    """A run whose plane-a failed with a log that names files under the data directory and the dataset."""
    api = live.api
    run_id = live.http.post("/api/v1/runs", json=RUN, headers=live.auth).json()["id"]
    rel = f"runs/{run_id}/plane-a/x/log.txt"
    path = api.services.store.path(rel)
    path.parent.mkdir(parents=True)
    data_dir = api.services.settings.data_dir.resolve()
    path.write_text(
        f'Traceback (most recent call last):\n  File "{data_dir}/datasets/x.py"\nFileNotFoundError: {path}\n'
    )
    with session_scope(api.services.factory) as s:
        seq = s.get(models.Run, run_id).submission.scenario.sequences[0]
        s.add(
            models.Artifact(
                run_id=run_id,
                sequence_id=seq.id,
                kind="log",
                relpath=rel,
                bytes=path.stat().st_size,
                sha256="0" * 64,
                content_type="text/plain",
            )
        )
    return run_id, data_dir


def test_a_log_is_for_its_owner_and_admins_with_paths_relative_to_the_data_directory(live: Live):
    run_id, data_dir = _failed_with_log(live)
    url = f"/api/v1/runs/{run_id}/artifacts/plane-a/log"
    refused(live, "GET", url, 401, "Authorization: Bearer")
    refused(live, "GET", url, 403, "the user who submitted it", headers=live.other)
    for headers in (live.auth, live.admin):
        resp = live.http.get(url, headers=headers)
        assert resp.status_code == 200 and "FileNotFoundError: artifacts/runs/" in resp.text
        assert str(data_dir) not in resp.text
    with session_scope(live.api.services.factory) as s:
        s.get(models.Run, run_id).failure_reason = f"plane-a: failed (FileNotFoundError: {data_dir}/artifacts/x)"
    for path in (f"/api/v1/runs/{run_id}", "/api/v1/runs"):
        shown = live.http.get(path).text
        assert "FileNotFoundError: artifacts/x" in shown and str(data_dir) not in shown, path


def test_a_symlinked_artifact_is_a_404(live: Live, tmp_path: Path):
    run_id, _ = _failed_with_log(live)
    outside = tmp_path / "secret.txt"
    outside.write_text("secret")
    log = live.api.services.store.path(f"runs/{run_id}/plane-a/x/log.txt")
    log.unlink()
    log.symlink_to(outside)
    refused(live, "GET", f"/api/v1/runs/{run_id}/artifacts/plane-a/log", 404, "missing", headers=live.auth)


# ------------------------------------------------------------------------------------------- weak points


def test_every_response_carries_the_security_headers(live: Live):
    for method, path, headers in (
        ("GET", "/", {}),
        ("GET", "/api/v1/runs", {}),
        ("POST", "/api/v1/runs", {}),  # a refusal before the app runs
        ("GET", "/runs?page=abc", {}),
    ):
        resp = live.http.request(method, path, headers=headers)
        assert resp.headers["x-content-type-options"] == "nosniff", path
        assert resp.headers["referrer-policy"] == "no-referrer"
        csp = resp.headers["content-security-policy"]
        assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp and "unsafe-inline" not in csp


def test_bad_page_values_on_pages_get_the_html_error_page(live: Live):
    for path in ("/runs?page=abc", "/runs?page=0", "/runs/abc"):
        resp = live.http.get(path)
        assert resp.status_code == 422 and resp.headers["content-type"].startswith("text/html"), path
        assert "Traceback" not in resp.text


def test_dataset_roots_are_for_admin_tokens_only(live: Live, tiny_root: Path):
    public = live.http.get("/api/v1/datasets").json()
    assert [d["name"] for d in public] == ["tiny"] and public[0]["root"] is None
    assert str(tiny_root) not in live.http.get("/api/v1/datasets", headers=live.auth).text
    assert live.http.get("/api/v1/datasets", headers=live.admin).json()[0]["root"] == str(tiny_root)
    refused(live, "GET", "/api/v1/datasets", 401, "unknown token", headers={"Authorization": "Bearer nsb_x"})


def test_the_embedded_database_and_broker_are_private(live: Live):
    settings = live.api.services.settings
    for name in ("nerfslam.sqlite", "broker.sqlite"):
        path = settings.data_dir / name
        assert path.exists() and path.stat().st_mode & 0o077 == 0, (name, oct(path.stat().st_mode))


def test_uploads_left_by_a_killed_request_are_removed_at_start(settings, tiny_root: Path):
    import os

    api = Api(settings)
    root = api.services.store.root
    old, fresh = root / "uploads" / "deadbeef", root / "uploads" / "cafe"
    for batch in (old, fresh):
        (batch / "plane-a").mkdir(parents=True)
        (batch / "plane-a" / ".mesh.ply.tmp-1").write_bytes(b"half")
    os.utime(old, (time.time() - 7200, time.time() - 7200))
    os.utime(old / "plane-a" / ".mesh.ply.tmp-1", (time.time() - 7200, time.time() - 7200))
    with serve(api):
        pass
    assert not old.exists() and fresh.exists()  # a young batch may be an upload still in flight


@pytest.mark.services
@pytest.mark.parametrize(
    ("path", "status"),
    [
        ("/compare?run=9223372036854775808&run=1", 404),  # PostgreSQL compares it as a bigint: no such run
        ("/compare?run=2147483648&run=1", 404),
        ("/api/v1/runs?scenario=%00", 400),
        ("/runs?scenario=%00", 400),
        ("/api/v1/leaderboards/tiny?hardware=%00", 400),
    ],
)
def test_numbers_and_nul_bytes_no_route_bounds_are_still_4xx_on_postgresql(live_pg: Live, path: str, status: int):
    resp = live_pg.http.get(path)
    assert resp.status_code == status, (path, resp.status_code, resp.text[:200])
    assert "Traceback" not in resp.text
    # the API answers in JSON, the pages with the error page
    kind = "application/json" if path.startswith("/api/") else "text/html"
    assert resp.headers["content-type"].startswith(kind), (path, resp.headers["content-type"])
    if "%00" in path:
        assert "NUL byte (%00)" in resp.text


def test_a_number_past_sqlites_integers_in_an_unbounded_parameter_is_a_422(live: Live):
    resp = live.http.get("/compare?run=9223372036854775808&run=1")
    assert resp.status_code == 422 and "at most 2147483647" in resp.text
    assert resp.headers["content-type"].startswith("text/html")
