"""A run through the worker, the database and the run page, as a visitor of the demo sees it: the ground truth
in the trajectory plot of a generated sequence (the replica layout keeps it one folder down), progress that
never counts past the total, provenance and protocol per sequence, and no server path on the page."""

from __future__ import annotations

import json
from pathlib import Path

from sqlalchemy import select

from server import models
from server.db import session_scope, upgrade_database
from server.redact import CODE_ROOT
from tests.support.service import Api, make_settings
from worker import pipeline

FRAMES = 8
CHEAP = [
    "max_frames=6",
    "mapping.first_iters=20",
    "mapping.iters=3",
    "tracking.iters=3",
    "mapping.every=3",
    "heldout_frames=1",
    "mesh_voxel_m=0.1",
]


def demo_like(tmp_path: Path) -> Api:
    """The demo-lab scenario in miniature: a synthetic lab scene generated on first use, replica format."""
    manifest = tmp_path / "synth.json"
    manifest.write_text(
        json.dumps(
            {
                "scenarios": [
                    {
                        "slug": "synth",
                        "title": "Synthetic lab",
                        "layout": "lab",
                        "dataset": "synth",
                        "protocol": "symmetric",
                        "synthetic": {"kind": "lab", "frames": FRAMES, "width": 64, "height": 48, "format": "replica"},
                        "sequences": [{"slug": "room-a", "path": "room-a", "seed": 1}],
                    }
                ]
            }
        )
    )
    settings = make_settings(tmp_path / "data", scenarios_file=manifest)
    upgrade_database(settings.resolved_database_url)
    return Api(settings)


def server_paths(api: Api) -> set[str]:
    data = api.services.settings.data_dir
    return {str(data.absolute()), str(data.resolve()), str(CODE_ROOT)}


def test_a_demo_run_page_shows_ground_truth_and_progress_within_the_total_and_no_server_path(
    tmp_path: Path, monkeypatch
):
    api = demo_like(tmp_path)
    resp = api.client.post(
        "/api/v1/runs",
        headers=api.auth,
        json={"method_name": "demo", "scenario": "synth", "preset": "quick", "overrides": CHEAP},
    )
    assert resp.status_code == 202, resp.text
    run_id = resp.json()["id"]
    seen: list[tuple[int | None, int | None, str | None]] = []
    write = pipeline.write_progress

    def recorded(factory, run, sequence, **values):
        write(factory, run, sequence, **values)
        # what the run page's script reads while the run goes on (web/static/js/pages.js)
        (live,) = api.client.get(f"/api/v1/runs/{run_id}").json()["sequences"]
        seen.append((live["frames_done"], live["total"], live["stage"]))

    monkeypatch.setattr(pipeline, "write_progress", recorded)
    monkeypatch.setattr(pipeline, "PROGRESS_EVERY_S", 0.0)  # every frame writes (the throttle is timing-dependent)
    settings = api.services.settings
    assert pipeline.execute_run(settings, api.services.factory, api.services.manifest, run_id) == "succeeded"

    assert seen and all(done is not None and 1 <= done <= total for done, total, _ in seen), seen
    assert seen[-1] == (6, 6, "evaluating")  # max_frames=6: the last frame, then scoring at frames_done == total
    assert [done for done, _, stage in seen if stage != "evaluating"] == list(range(1, 7))

    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    metrics = result["metrics"]
    assert metrics["protocol"] == "symmetric" and metrics["provenance"]["threads"] >= 1
    assert metrics["rpe_trans_cm"] is not None and metrics["ate_rot_deg"] is not None

    plots = api.client.get(f"/runs/{run_id}/sequences/room-a/plots.json").json()
    assert plots["problems"] == []
    trajectory = plots["trajectory"]
    assert trajectory["gt"] is not None and len(trajectory["gt"][0]) == 6
    assert trajectory["ate_rmse_cm"] == metrics["ate_cm"]

    page = api.client.get(f"/runs/{run_id}")
    assert page.status_code == 200
    leaked = [p for p in server_paths(api) if p in page.text]
    assert not leaked, leaked
    assert 'id="provenance-table"' in page.text and metrics["provenance"]["cpu_model"] in page.text
    assert '<td class="text" data-protocol>symmetric</td>' in page.text
    assert '<th title="lower is better">RPE' in page.text  # the trajectory's extra columns


def test_a_failed_sequence_shows_its_error_without_server_paths_and_its_log_to_its_owner(
    api: Api, tiny_root: Path, tmp_path: Path
):
    """The dataset moved after the submission: the error names the missing folder and the traceback every
    source file, by absolute path; the page names them from the dataset's and the code's roots."""
    run_id = api.queue_tiny_run(tiny_root, method_name="moved", sequences=["plane-a"], overrides=CHEAP)
    moved = tmp_path / "moved"
    with session_scope(api.services.factory) as s:
        s.scalar(select(models.Dataset).where(models.Dataset.name == "tiny")).root = str(moved)
    assert pipeline.execute_run(api.services.settings, api.services.factory, api.services.manifest, run_id) == "failed"
    (result,) = api.client.get(f"/api/v1/runs/{run_id}/results").json()
    assert str(moved) not in result["error"] and "<dataset tiny>/plane-a" in result["error"]  # the API, too
    log_url = f"/api/v1/runs/{run_id}/artifacts/plane-a/log"
    assert api.client.get(log_url).status_code == 401  # the log is for its submitter and admins (docs/rest.md)
    log = api.client.get(log_url, headers=api.auth).text  # the whole traceback, the server's folders named
    assert "Traceback" in log and "<code>/worker/pipeline.py" in log and str(CODE_ROOT) not in log
    page = api.client.get(f"/runs/{run_id}").text
    assert 'class="error-message"' in page and "Traceback" not in page and log_url in page
    assert "&lt;dataset tiny&gt;/plane-a" in page
    leaked = [p for p in server_paths(api) | {str(moved), str(tiny_root)} if p in page]
    assert not leaked, leaked
