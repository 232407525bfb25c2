import json
from pathlib import Path

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from engine.cli import main
from engine.data.writers import write_replica
from engine.metrics.catalog import TRAJECTORY_KEYS
from engine.metrics.evaluate import evaluate_run, format_metrics_table, load_trajectory_for
from engine.metrics.trajectory import write_tum_trajectory
from tests.support.room import INTRINSICS, camera_loop, make_sequence, room_mesh


def rigid(rotvec, translation) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    transform[:3, 3] = translation
    return transform


def test_trajectory_only_gives_the_ate_keys(tmp_path):
    sequence = make_sequence(tmp_path)
    sequence.gt_poses[5] = np.nan  # invalid ground truth is dropped, not an error
    estimate = rigid([0.0, 0.7, 0.1], [1.0, 2.0, -1.0]) @ camera_loop(16)
    estimate[:, :3, 3] += [[0.0, 0.01 * (-1) ** i, 0.0] for i in range(16)]  # +-1 cm along y
    metrics = evaluate_run(sequence, estimate, None, None)
    assert set(metrics) == set(TRAJECTORY_KEYS)
    # the alternating +-1 cm is not absorbed by a rigid motion, up to the one dropped frame's imbalance
    assert metrics["ate_cm"] == pytest.approx(1.0, abs=0.01)


def test_culling_scores_only_what_the_ground_truth_cameras_see(tmp_path):
    sequence = make_sequence(tmp_path)
    outside = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    outside.apply_translation((4.0, 0.0, 0.0))  # behind the x = 2 wall: no camera sees it
    prediction = trimesh.util.concatenate([room_mesh(), outside])
    culled = evaluate_run(sequence, None, None, prediction, protocol="symmetric", mode="surface", n_samples=20_000)
    uncut = evaluate_run(sequence, None, None, prediction, mode="surface", n_samples=20_000, cull=False)
    assert set(culled) == {"acc_cm", "comp_cm", "comp_ratio", "precision", "recall", "fscore"}
    assert culled["acc_cm"] < 1e-3 and culled["comp_cm"] < 1e-3 and culled["comp_ratio"] == 100.0
    assert uncut["acc_cm"] > 1.0 and uncut["precision"] < 100.0
    assert uncut["comp_cm"] < 1e-3


def test_the_paper_protocol_scores_against_the_uncut_ground_truth(tmp_path):
    """paper: only the reconstruction is culled, so ground truth no camera saw (the table's underside) counts
    against Comp; symmetric culls both and does not see it. Acc is the same under both."""
    sequence = make_sequence(tmp_path)
    kwargs = {"mode": "surface", "n_samples": 20_000, "icp": False}  # the protocols alone, no alignment
    paper = evaluate_run(sequence, None, None, room_mesh(), **kwargs)
    symmetric = evaluate_run(sequence, None, None, room_mesh(), protocol="symmetric", **kwargs)
    assert paper["acc_cm"] < 1e-3 and symmetric["acc_cm"] < 1e-3
    assert symmetric["comp_cm"] < 1e-3 and paper["comp_cm"] > 0.1
    with pytest.raises(ValueError, match="unknown evaluation protocol 'both'"):
        evaluate_run(sequence, None, None, room_mesh(), protocol="both")


def test_culling_does_not_depend_on_the_tessellation(tmp_path):
    """A room whose walls are two triangles each culls like the same room finely tessellated: a face is kept
    when one corner is seen, so unsplit faces would keep every wall whole."""
    sequence = make_sequence(tmp_path)
    coarse = trimesh.creation.box(extents=(4.0, 2.5, 3.0))  # 12 triangles
    fine = coarse.subdivide_to_size(0.04)
    partial = trimesh.creation.box(extents=(4.0, 2.5, 3.0)).subdivide_to_size(0.04)
    partial.update_faces(partial.triangles_center[:, 0] > 1.0)  # only the +x end of the room was reconstructed
    scores = [
        evaluate_run(
            sequence,
            None,
            None,
            partial,
            protocol="symmetric",
            gt_mesh=_export(gt, tmp_path / f"{i}.ply"),
            mode="surface",
            n_samples=20_000,
        )
        for i, gt in enumerate((coarse, fine))
    ]
    assert scores[0]["comp_cm"] == pytest.approx(scores[1]["comp_cm"], rel=0.05)
    assert scores[0]["comp_ratio"] == pytest.approx(scores[1]["comp_ratio"], abs=2.0)


def _export(mesh: trimesh.Trimesh, path: Path) -> Path:
    mesh.export(path)
    return path


def test_ground_truth_mesh_is_found_or_named(tmp_path):
    sequence = make_sequence(tmp_path)
    mesh = room_mesh()
    other = tmp_path / "elsewhere.ply"
    mesh.export(other)
    sequence.gt_mesh_path.unlink()
    with pytest.raises(ValueError, match=f"ground-truth mesh {sequence.gt_mesh_path} does not exist"):
        evaluate_run(sequence, None, None, mesh)
    metrics = evaluate_run(sequence, None, None, mesh, gt_mesh=other, mode="surface", n_samples=2_000, icp=False)
    assert metrics["acc_cm"] < 1e-3
    sequence.gt_mesh_path = None
    with pytest.raises(ValueError, match="--gt-mesh"):
        evaluate_run(sequence, None, None, mesh)


def test_bad_trajectory_input_is_rejected(tmp_path):
    sequence = make_sequence(tmp_path, n=8)
    with pytest.raises(ValueError, match=r"frame indices must lie in 0..7"):
        evaluate_run(sequence, camera_loop(3), np.array([0, 4, 8]), None)
    with pytest.raises(ValueError, match="3 frame indices for a trajectory of 4 poses"):
        evaluate_run(sequence, camera_loop(4), np.array([0, 1, 2]), None)
    with pytest.raises(ValueError, match=r"\[N, 4, 4\]"):
        evaluate_run(sequence, np.zeros((4, 3, 4)), None, None)
    with pytest.raises(ValueError, match="no part of the reconstructed mesh is seen"):
        far_away = room_mesh().apply_translation((0, 100.0, 0))  # far above every view
        evaluate_run(sequence, None, None, far_away)


def test_tum_trajectory_with_timestamps_is_matched_to_the_sequence(tmp_path):
    sequence = make_sequence(tmp_path, n=8)
    sequence.timestamps = 1000.0 + 0.1 * np.arange(8)
    path = tmp_path / "estimate.txt"
    # frames 1, 3, 4, 6 at 5 ms clock offset, plus a pose between frames that matches nothing
    write_tum_trajectory(
        path, sequence.gt_poses[[1, 3, 4, 6, 6]], np.array([1000.105, 1000.305, 1000.405, 1000.605, 1000.655])
    )
    c2w, frames = load_trajectory_for(sequence, path)
    np.testing.assert_array_equal(frames, [1, 3, 4, 6])
    np.testing.assert_allclose(c2w, sequence.gt_poses[[1, 3, 4, 6]], atol=1e-8)


def test_metrics_table_lists_known_metrics_in_order_with_units():
    table = format_metrics_table({"comp_cm": 2.5, "ate_cm": 1.23456, "acc_cm": float("nan")})
    lines = table.splitlines()
    assert lines[2].startswith("ATE RMSE (cm)") and lines[2].endswith("1.235")
    assert lines[3].startswith("Acc (cm)") and lines[3].endswith("-")
    assert lines[4].startswith("Comp (cm)") and lines[4].endswith("2.500")


def test_eval_command_on_a_replica_layout(tmp_path, capsys):
    gt_path = tmp_path / "gt.ply"
    room_mesh().export(gt_path)
    poses = camera_loop(6)
    black = [np.zeros((24, 32, 3), np.float32)] * 6
    scene = write_replica(
        tmp_path / "Replica", "room", black, [np.ones((24, 32), np.float32)] * 6, poses, INTRINSICS, mesh_path=gt_path
    )
    estimate = tmp_path / "trajectory.txt"
    write_tum_trajectory(estimate, rigid([0.2, 0.0, 0.0], [0.5, 0.0, 0.0]) @ poses, np.arange(6.0))
    out = tmp_path / "out" / "metrics.json"
    code = main(
        [
            "eval",
            "--dataset",
            str(scene),
            "--trajectory",
            str(estimate),
            "--mesh",
            str(gt_path),
            "--protocol",
            "symmetric",
            "--mode",
            "surface",
            "--samples",
            "5000",
            "--json",
            str(out),
        ]
    )
    printed = capsys.readouterr().out
    assert code == 0
    assert "ATE RMSE (cm)" in printed and "Comp% (< 5 cm)" in printed
    metrics = json.loads(out.read_text())
    assert metrics["ate_cm"] < 1e-5 and metrics["acc_cm"] < 1e-3 and metrics["comp_ratio"] == 100.0

    code = main(
        ["eval", "--dataset", str(scene), "--trajectory", str(estimate), "--mesh", str(tmp_path / "missing.ply")]
    )
    assert code == 2
    assert f"reconstructed mesh {tmp_path / 'missing.ply'} does not exist" in capsys.readouterr().err


def test_eval_on_a_sequence_without_a_ground_truth_mesh_scores_the_trajectory(tmp_path, capsys):
    """TUM RGB-D has no ground-truth mesh: `nerfslam eval` prints ATE and RPE and no error; with a mesh it
    prints the trajectory's numbers and then says why the mesh cannot be scored."""
    from engine.data.writers import write_tum

    poses = camera_loop(10)
    times = 100.0 + 0.1 * np.arange(10)
    frames = [np.zeros((480, 640, 3), np.float32)] * 10  # the freiburg1 camera
    scene = write_tum(
        tmp_path / "rgbd_dataset_freiburg1_test",
        frames,
        [np.ones((480, 640), np.float32)] * 10,
        times,
        times,
        poses,
        times,
    )
    estimate = poses.copy()
    estimate[1::2, 0, 3] += 0.01  # every other camera 1 cm off
    trajectory = tmp_path / "est.txt"
    write_tum_trajectory(trajectory, estimate, times)
    out = tmp_path / "eval.json"
    assert main(["eval", "--dataset", str(scene), "--trajectory", str(trajectory), "--json", str(out)]) == 0
    printed = capsys.readouterr()
    assert "ATE RMSE (cm)" in printed.out and "RPE translation RMSE" in printed.out and printed.err == ""
    metrics = json.loads(out.read_text())
    assert metrics["rpe_trans_cm"] == pytest.approx(1.0, abs=1e-6)  # every 1-frame pair is 1 cm off
    assert metrics["ate_cm"] == pytest.approx(0.5, abs=0.02)
    mesh = _export(room_mesh(), tmp_path / "mesh.ply")
    code = main(["eval", "--dataset", str(scene), "--trajectory", str(trajectory), "--mesh", str(mesh)])
    captured = capsys.readouterr()
    assert code == 2 and "ATE RMSE (cm)" in captured.out and "has no ground-truth mesh" in captured.err
