"""One composition of run, evaluate and write: `nerfslam run` and the service's worker give the same
metrics.json for the same config and sequence (engine.pipeline.run_and_evaluate behind both)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from engine.cli import main
from server import models
from server.db import session_scope
from tests.support.service import Api
from worker import pipeline

CHEAP = [
    "max_frames=6",
    "mapping.first_iters=20",
    "mapping.iters=3",
    "tracking.iters=3",
    "mapping.every=3",
    "heldout_frames=1",
    "mesh_voxel_m=0.1",
]
WALL_CLOCK = {"tracking_ms", "mapping_ms", "total_s", "peak_memory_mb"}  # measured, not computed


@pytest.mark.slow
def test_cli_and_worker_write_the_same_metrics(api: Api, tiny_root: Path, tmp_path: Path):
    run_id = api.queue_tiny_run(tiny_root, method_name="same", sequences=["plane-a"], overrides=CHEAP)
    settings = api.services.settings
    assert pipeline.execute_run(settings, api.services.factory, api.services.manifest, run_id) == "succeeded"
    stored = api.client.get(f"/api/v1/runs/{run_id}/artifacts/plane-a/metrics")
    assert stored.status_code == 200
    worker_metrics = stored.json()

    out = tmp_path / "cli"
    code = main(
        [
            "run",
            "--preset",
            "quick",
            *(f"--set={s}" for s in CHEAP),
            "--dataset",
            str(tiny_root / "plane-a"),
            "--out",
            str(out),
            "--eval-samples",
            str(settings.eval_samples),
            "--protocol",
            "symmetric",
        ]
    )
    assert code == 0
    cli_metrics = json.loads((out / "metrics.json").read_text())

    assert set(cli_metrics) == set(worker_metrics)
    assert cli_metrics["ate_cm"] is not None and cli_metrics["acc_cm"] is not None
    same = {k: v for k, v in cli_metrics.items() if k not in WALL_CLOCK}
    assert same == {k: v for k, v in worker_metrics.items() if k not in WALL_CLOCK}
    # and the database's row holds the same summary the file does
    with session_scope(api.services.factory) as s:
        (row,) = s.get(models.Run, run_id).results
        summary = row.metrics.model_dump(mode="json", exclude_unset=True)
        assert {k: v for k, v in summary.items() if k not in WALL_CLOCK} == same
