"""External uploads (docs/rest.md, "External results"): every bad file a 422 naming its field, text fields within
their limits, nothing stored for a refused upload, nothing left by a killed one."""

from __future__ import annotations

import io
import json
import time
import zipfile
from pathlib import Path

import pytest
import trimesh

from server import models
from worker import pipeline
from server.db import session_scope, upgrade_database
from tests.support.live import Live, refused, serve, served
from tests.support.service import FRAMES, Api, make_settings

pytestmark = pytest.mark.usefixtures("no_traceback")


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


# ------------------------------------------------------------- checked while streamed, decoded in a bounded child


def _obj(vertices: int) -> bytes:
    rows = [f"v {i} {i % 7} 0" for i in range(vertices)] + [f"f {i} {i + 1} {i + 2}" for i in range(1, vertices - 1)]
    return ("\n".join(rows) + "\n").encode()


@pytest.fixture
def undecoded(monkeypatch):
    """The decoding child must not run: a refusal here comes from the checks made while the file streamed."""
    from server.routers.api import external

    async def decode(*args, **kwargs):
        raise AssertionError("the mesh was decoded")

    monkeypatch.setattr(external, "check_mesh_bounded", decode)


PLY_HEADER = (
    b"ply\nformat binary_little_endian 1.0\nelement vertex 30000000\nproperty float x\nproperty float y\n"
    b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
)


@pytest.mark.parametrize(
    ("content", "limits", "says"),
    [
        (PLY_HEADER + b"\0" * 4096, {}, "has 30000000 vertices and 1 faces (read so far)"),
        (PLY_HEADER.replace(b"30000000", b"3").replace(b"element face 1\n", b""), {}, "declares no faces"),
        (b"ply\nformat ascii 1.0\n" + b"comment x\n" * 8000, {}, "PLY header longer than 65536 bytes"),
        (_obj(300), {"MAX_MESH_VERTICES": 100}, "the limits are 100 and"),
        (_obj(300), {"FORMAT_MAX_BYTES": {".ply": 10**9, ".obj": 4096, "trajectory": 10**9}}, "limit of an OBJ mesh"),
    ],
)
def test_a_mesh_over_its_format_limits_is_refused_before_it_is_decoded(
    live: Live, undecoded, monkeypatch, content: bytes, limits: dict, says: str
):
    from server import uploads

    for name, value in limits.items():
        monkeypatch.setattr(uploads, name, value)
    files = {"mesh:plane-a": ("m", content), "trajectory:plane-a": ("t.txt", _trajectory())}
    resp = refused(live, "POST", "/api/v1/external-runs", 422, says, data=EXTERNAL, files=files, headers=live.auth)
    assert [d["field"] for d in resp.json()["detail"]] == ["mesh:plane-a"]


def test_a_trajectory_over_its_byte_cap_is_refused_while_it_streams(live: Live, undecoded, monkeypatch):
    from server import uploads

    monkeypatch.setitem(uploads.FORMAT_MAX_BYTES, "trajectory", 100)
    files = {"mesh:plane-a": ("m.ply", _mesh_ply()), "trajectory:plane-a": ("t.txt", _trajectory())}
    resp = refused(
        live,
        "POST",
        "/api/v1/external-runs",
        422,
        "limit of a trajectory",
        data=EXTERNAL,
        files=files,
        headers=live.auth,
    )
    assert [d["field"] for d in resp.json()["detail"]] == ["trajectory:plane-a"]


def test_a_file_sent_twice_is_a_422_naming_it(live: Live):
    """Two parts for one sequence's mesh: neither is silently dropped, the form is refused."""
    files = [
        ("mesh:plane-a", ("first.ply", _mesh_ply())),
        ("mesh:plane-a", ("second.ply", _mesh_ply())),
        ("trajectory:plane-a", ("t.txt", _trajectory())),
    ]
    resp = refused(
        live, "POST", "/api/v1/external-runs", 422, "sent twice", data=EXTERNAL, files=files, headers=live.auth
    )
    assert [d["field"] for d in resp.json()["detail"]] == ["mesh:plane-a"]


def test_a_mesh_is_decoded_under_the_childs_memory_limit(tmp_path: Path):
    """The decoding child answers a mesh it cannot decode within its address space with a 422 message, and a
    good one with the file to keep; the API process never decodes it."""
    import asyncio

    from server import uploads

    obj = tmp_path / "mesh.obj"
    obj.write_bytes(_obj(200_000))
    with pytest.raises(uploads.UploadInvalid, match="256 MB"):
        asyncio.run(uploads.check_mesh_bounded("mesh:plane-a", obj, uploads.OBJ, 256))
    small = tmp_path / "small.obj"
    small.write_bytes(_obj(50))
    kept = asyncio.run(uploads.check_mesh_bounded("mesh:plane-a", small, uploads.OBJ, 2048))
    assert kept == tmp_path / "small.ply" and kept.is_file() and not small.exists()
