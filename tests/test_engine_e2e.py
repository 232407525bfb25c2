"""The whole SLAM loop on a tiny synthetic sequence, on the CPU (engine.run_sequence and `nerfslam run`)."""

import json

import numpy as np
import pytest

from engine import load_config, run_sequence
from engine.cli import main
from engine.data import open_sequence
from engine.data.synthetic.generate import generate_scene
from engine.metrics.trajectory import ate

# 20 frames of a 100-frame loop (2.4 cm and 3.6 degrees per frame) at 64x48; a protocol cut down so the
# whole loop runs in well under a minute on a laptop CPU. 384 tracking rays, not 256: with 256 the tracked ATE sat
# on the 3x margin below and fell either side of it with the CPU's rounding
TINY = [
    "max_frames=20", "mapping.first_iters=80", "mapping.first_pixels=384", "mapping.iters=10", "mapping.pixels=384",
    "sampling.free_samples=16", "sampling.surface_samples=8", "tracking.iters=10", "tracking.pixels=384",
    "tracking.edge_px=4", "tracking.lr_rot=0.003", "tracking.lr_trans=0.003", "heldout_frames=2", "mesh_voxel_m=0.08",
    "mapping.every=5",
]  # fmt: skip
# for runs whose trajectory does not depend on the map quality: the fewest iterations
CHEAP = ["mapping.first_iters=3", "mapping.iters=2"]


@pytest.fixture(scope="session")
def tiny_lab(tmp_path_factory):
    return generate_scene(tmp_path_factory.mktemp("synth"), "lab", 100, 64, 48, seed=0, fmt="replica", progress=False)


@pytest.fixture(scope="session")
def slam_run(tiny_lab):
    progress = []
    result = run_sequence(load_config("quick", overrides=TINY), open_sequence(tiny_lab), on_progress=progress.append)
    return result, progress


@pytest.mark.slow
def test_tracking_beats_constant_velocity_by_3x(tiny_lab, slam_run):
    result, progress = slam_run
    sequence = open_sequence(tiny_lab)
    assert result.status == "succeeded" and list(result.frame_indices) == list(range(20))
    gt = sequence.gt_poses[:20]
    tracked = ate(result.trajectory, gt).rmse_cm
    blind = run_sequence(
        load_config("quick", overrides=[*TINY, *CHEAP, "tracking.enabled=false", "mapping.optimise_poses=false"]),
        sequence,
    )
    constant_velocity = ate(blind.trajectory, gt).rmse_cm
    assert tracked * 3 <= constant_velocity, (tracked, constant_velocity)
    # the anchor is exact, keyframes every 5th frame, the stores and timings are filled
    assert np.array_equal(result.trajectory[0], gt[0])
    assert result.keyframes == [0, 5, 10, 15]
    assert len(result.tracking_ms) == 19 and len(result.mapping_ms) == 3
    assert len(result.curves["psnr"]) == 3 * 10 and result.procedural["psnr"] > 10
    assert result.heldout["psnr"] > 10 and result.model_mb > 0 and result.peak_memory_mb > 0
    assert result.mesh is not None and len(result.mesh.faces) > 100
    # one progress report per frame, the running ATE from the third frame on
    assert [p.frames_done for p in progress] == list(range(1, 21)) and progress[1].ate_cm is None
    assert progress[-1].ate_cm == pytest.approx(ate(result.raw_trajectory, gt).rmse_cm)


@pytest.mark.slow
def test_mapping_from_ground_truth_poses_reproduces_them_exactly(tiny_lab):
    sequence = open_sequence(tiny_lab)
    result = run_sequence(load_config("quick", overrides=[*TINY, *CHEAP, "poses.source=gt"]), sequence)
    assert result.status == "succeeded" and result.tracking_ms == []
    assert np.array_equal(result.trajectory, sequence.gt_poses[:20])
    assert np.array_equal(result.raw_trajectory, sequence.gt_poses[:20])


@pytest.mark.slow
def test_huge_learning_rates_diverge_and_still_write(tiny_lab, tmp_path):
    overrides = [
        *TINY,
        "field.lr.grid=1.0",
        "field.lr.decoder=1.0",
        "mapping.first_iters=200",
        "tracking.lr_rot=1.0",
        "tracking.lr_trans=1.0",
    ]
    result = run_sequence(load_config("quick", overrides=overrides), open_sequence(tiny_lab))
    # an exploding loss or a camera thrown off by the tracker, whichever comes first: both name their limit
    assert result.status == "diverged" and "divergence." in result.error
    paths = result.write(tmp_path)
    summary = json.loads(paths["metrics"].read_text())
    assert summary["status"] == "diverged" and summary["error"] == result.error


@pytest.mark.slow
def test_should_stop_cancels_between_frames(tiny_lab):
    seen = []
    result = run_sequence(
        load_config("quick", overrides=[*TINY, *CHEAP, "tracking.iters=1"]),
        open_sequence(tiny_lab),
        on_progress=seen.append,
        should_stop=lambda: len(seen) >= 3,
    )
    assert result.status == "cancelled" and list(result.frame_indices) == [0, 1, 2]
    assert len(result.trajectory) == 3 and "cancelled before frame 3" in result.log


@pytest.mark.slow
def test_cli_run_writes_every_artifact_and_maps_from_a_trajectory_file(tiny_lab, tmp_path, capsys):
    # enough initialisation for a surface to mesh and evaluate; little tracking
    sets = [
        arg
        for item in [*TINY, "mapping.first_iters=30", "mapping.iters=3", "tracking.iters=2"]
        for arg in ("--set", item)
    ]
    out = tmp_path / "run"
    # 50k evaluation samples instead of 200k: the same scoring and files, a quarter of the nearest-neighbour work
    args = ["run", "--preset", "quick", *sets, "--eval-samples", "50000", "--dataset", str(tiny_lab), "--out", str(out)]
    code = main(args)
    assert code == 0
    for name in (
        "trajectory.txt",
        "traj.txt",
        "trajectory_raw.txt",
        "metrics.json",
        "curves.json",
        "config.json",
        "mesh.ply",
        "trajectory_plot.json",
        "accuracy_map.ply",
        "completion_map.ply",
    ):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    # the heat maps: every vertex of the reconstruction as scored has a distance, and their mean is of the
    # order of Acc (exact distances at the vertices, Acc averages nearest samples over the area)
    from engine.mesh.distance_map import read_distance_map

    accuracy = read_distance_map(out / "accuracy_map.ply")
    assert len(accuracy.distances) > 0 and np.isfinite(accuracy.distances).all()
    assert 0.2 < 100 * accuracy.distances.mean() / metrics["acc_cm"] < 2.0
    plot = json.loads((out / "trajectory_plot.json").read_text())
    assert plot["keyframes"] and all(np.asarray(k["c2w"]).shape == (4, 4) for k in plot["keyframes"])
    assert plot["keyframes"][0]["frame"] == 0  # the first frame is the first keyframe
    for key in (
        "ate_cm",
        "ate_raw_cm",
        "acc_cm",
        "comp_cm",
        "comp_ratio",
        "procedural_psnr",
        "heldout_psnr",
        "tracking_ms",
        "mapping_ms",
        "total_s",
        "model_mb",
        "peak_memory_mb",
    ):
        assert metrics[key] is not None, key
    # the same output folder is refused: nothing stored is overwritten
    assert main(["run", "--preset", "quick", *sets, "--dataset", str(tiny_lab), "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    # mapping from the trajectory just written reproduces it (up to the file's 9 decimals)
    mapped = tmp_path / "mapped"
    code = main(
        [
            "run",
            "--preset",
            "quick",
            *sets,
            "--eval-samples",
            "50000",
            "--dataset",
            str(tiny_lab),
            "--out",
            str(mapped),
            "--poses",
            str(out / "trajectory.txt"),
        ]
    )
    assert code == 0
    from engine.metrics.trajectory import read_trajectory

    _, given = read_trajectory(out / "trajectory.txt")
    _, reproduced = read_trajectory(mapped / "trajectory.txt")
    np.testing.assert_allclose(reproduced, given, atol=1e-8)


def test_cli_bad_config_exits_2_naming_the_key(tiny_lab, tmp_path, capsys):
    code = main(
        ["run", "--preset", "quick", "--set", "tracking.itres=3", "--dataset", str(tiny_lab), "--out", str(tmp_path)]
    )
    assert code == 2
    assert "tracking.itres: unknown key" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()
