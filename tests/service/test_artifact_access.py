"""Who reads a run's artifacts, and what: logs for their owner and admins with relative paths; nothing outside the
store through a symlink."""

from __future__ import annotations

from pathlib import Path

import pytest

from server import models
from server.db import session_scope
from tests.support.live import RUN, Live, refused

pytestmark = pytest.mark.usefixtures("no_traceback")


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


def test_a_symlinked_artifact_is_missing_on_the_pages_too(live: Live, tmp_path: Path):
    """The viewer's mesh and the plots read stored files as the API does: a link out of the store is a 404
    (the mesh) or a missing plot, never a 500."""
    run_id, _ = _failed_with_log(live)
    store = live.api.services.store
    outside = tmp_path / "outside.json"
    outside.write_text('{"frames": [0], "estimate": [[0, 0, 0]]}')
    with session_scope(live.api.services.factory) as s:
        seq = s.get(models.Run, run_id).submission.scenario.sequences[0]
        for kind, name in (("mesh", "mesh.ply"), ("trajectory_plot", "trajectory_plot.json")):
            link = store.path(f"runs/{run_id}/plane-a/x/{name}")
            link.symlink_to(outside)
            s.add(
                models.Artifact(
                    run_id=run_id,
                    sequence_id=seq.id,
                    kind=kind,
                    relpath=f"runs/{run_id}/plane-a/x/{name}",
                    bytes=1,
                    sha256="0" * 64,
                    content_type="application/octet-stream",
                )
            )
    mesh = live.http.get(f"/runs/{run_id}/sequences/plane-a/mesh.ply")
    assert mesh.status_code == 404 and "has no mesh" in mesh.text
    plots = live.http.get(f"/runs/{run_id}/sequences/plane-a/plots.json")
    assert plots.status_code == 200 and plots.json()["trajectory"] is None, plots.text
