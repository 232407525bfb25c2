"""`nerfslam eval` on a demo sequence, given the files the board scored and no --protocol, reproduces that
sequence's board: it picks the symmetric protocol of the synthetic scenarios (the generated scene carries the
generator's marker) and prints why. The files are another system's run (an external submission: no SLAM
needed, so the test takes seconds): the ground-truth trajectory, slightly bent, and the ground-truth mesh
with a part cut away, so that Acc, Comp and Comp% all carry a real value."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from engine.cli import main
from engine.data import open_sequence
from engine.metrics.trajectory import write_tum_trajectory
from server.db import upgrade_database
from tests.support.service import Api, make_settings
from worker import pipeline

SCENARIO = {  # demo-lab in miniature: a synthetic lab scene generated on first use
    "slug": "synth",
    "title": "Synthetic lab",
    "layout": "lab",
    "dataset": "synth",
    "protocol": "symmetric",
    "synthetic": {"kind": "lab", "frames": 8, "width": 64, "height": 48, "format": "replica"},
    "sequences": [{"slug": "room-a", "path": "room-a", "seed": 1}],
}


def test_eval_on_a_demo_sequence_gives_its_board_comp(tmp_path: Path, capsys):
    manifest = tmp_path / "synth.json"
    manifest.write_text(json.dumps({"scenarios": [SCENARIO]}))
    settings = make_settings(tmp_path / "data", scenarios_file=manifest, lease_s=120.0)
    upgrade_database(settings.resolved_database_url)
    api = Api(settings)
    scene = pipeline.ensure_synthetic(settings, api.services.manifest.get("synth"), "room-a")
    sequence = open_sequence(scene)

    trajectory = tmp_path / "trajectory.txt"
    bent = sequence.gt_poses.copy()
    bent[:, 0, 3] += 0.01 * np.arange(len(bent))  # drifting 1 cm a frame along x
    write_tum_trajectory(trajectory, bent, np.arange(len(bent), dtype=np.float64))
    mesh = trimesh.load(sequence.gt_mesh_path, force="mesh")
    keep = mesh.triangles_center[:, 0] < np.percentile(mesh.triangles_center[:, 0], 70)  # a part never built
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    mesh.apply_translation((0.01, 0.0, 0.0))  # and 1 cm off, so Acc is not zero either
    mesh_path = tmp_path / "mesh.ply"
    mesh.export(mesh_path)

    files = {
        "trajectory:room-a": ("trajectory.txt", trajectory.read_bytes()),
        "mesh:room-a": ("mesh.ply", mesh_path.read_bytes()),
    }
    data = {"method_name": "other slam", "scenario": "synth"}
    resp = api.client.post("/api/v1/external-runs", data=data, files=files, headers=api.auth)
    assert resp.status_code == 202, resp.text
    run_id = resp.json()["id"]
    assert pipeline.execute_run(settings, api.services.factory, api.services.manifest, run_id) == "succeeded"
    board = api.client.get("/api/v1/leaderboards/synth/sequences/room-a").json()
    (row,) = board["rows"]
    precision = {c["key"]: c["precision"] for c in board["columns"]}

    out = tmp_path / "eval.json"
    argv = ["eval", "--dataset", str(scene), "--trajectory", str(trajectory), "--mesh", str(mesh_path)]
    assert main([*argv, "--json", str(out)]) == 0
    assert "scored with the symmetric protocol: a generated scene" in capsys.readouterr().out
    ours = json.loads(out.read_text())
    for key in ("comp_cm", "comp_ratio", "acc_cm", "ate_cm"):
        shown = row["cells"][key]["value"]
        assert shown is not None and shown > 0, key
        assert round(ours[key], precision[key]) == round(shown, precision[key]), key

    assert main([*argv, "--protocol", "paper", "--json", str(out)]) == 0
    assert "scored with the paper protocol: as asked with --protocol" in capsys.readouterr().out
