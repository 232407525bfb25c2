import numpy as np
import pytest
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D
from scipy.spatial.transform import Rotation

from engine.data.sequence import CV_TO_GL
from engine.metrics.trajectory import (
    align_rigid,
    ate,
    ate_rotation_deg,
    match_frames,
    read_trajectory,
    rpe,
    write_replica_traj,
    write_tum_trajectory,
)


def random_poses(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    poses[:, :3, 3] = np.cumsum(rng.normal(scale=0.1, size=(n, 3)), axis=0)  # a random walk
    return poses


def rigid(rotvec, translation) -> np.ndarray:
    transform = np.eye(4)
    transform[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    transform[:3, 3] = translation
    return transform


def test_ate_is_zero_after_a_rigid_transform_of_the_ground_truth():
    gt = random_poses(40, seed=0)
    est = rigid([0.3, -1.2, 2.0], [5.0, -3.0, 1.5]) @ gt
    result = ate(est, gt)
    assert result.rmse < 1e-9 and result.max < 1e-9
    assert result.n_valid == 40 and result.scale == 1.0


def test_ate_hand_computed_for_errors_no_rigid_motion_can_absorb():
    # a square in the z = 0 plane plus its centre; z errors +d, -d, +d, -d at the corners are orthogonal to
    # every translation and small rotation, so the best alignment is the identity and the errors stay
    d = 0.03
    xyz = np.array([[1, 1, 0], [-1, 1, 0], [-1, -1, 0], [1, -1, 0], [0, 0, 0]], dtype=float)
    gt = np.tile(np.eye(4), (5, 1, 1))
    gt[:, :3, 3] = xyz
    est = gt.copy()
    est[:, 2, 3] += [d, -d, d, -d, 0]
    result = ate(est, gt)
    np.testing.assert_allclose(result.errors, [d, d, d, d, 0], atol=1e-12)
    assert result.rmse == pytest.approx(d * np.sqrt(4 / 5), abs=1e-12)
    assert result.mean == pytest.approx(4 * d / 5, abs=1e-12)
    assert result.median == pytest.approx(d, abs=1e-12)
    assert result.max == pytest.approx(d, abs=1e-12)
    assert result.rmse_cm == pytest.approx(100 * d * np.sqrt(4 / 5), abs=1e-10)


def test_invalid_ground_truth_and_estimates_are_dropped_from_both():
    gt = random_poses(20, seed=1)
    est = gt.copy()
    est[:, :3, 3] += np.random.default_rng(1).normal(scale=0.02, size=(20, 3))
    reference = ate(np.delete(est, [3, 5, 8], axis=0), np.delete(gt, [3, 5, 8], axis=0))
    gt_bad, est_bad = gt.copy(), est.copy()
    gt_bad[3] = np.nan
    gt_bad[5, 0, 3] = -np.inf
    est_bad[8, 1, 3] = np.nan
    est_bad[3, :3, 3] = 1e6  # garbage estimate where the ground truth is invalid must not count
    result = ate(est_bad, gt_bad)
    assert result.n_valid == 17
    assert not result.valid[[3, 5, 8]].any()
    assert result.rmse == pytest.approx(reference.rmse, abs=1e-12)


def test_ate_needs_three_valid_frames_and_equal_shapes():
    gt = random_poses(4, seed=2)
    gt[1:3] = np.nan
    with pytest.raises(ValueError, match="at least 3 frames"):
        ate(gt.copy(), gt)
    with pytest.raises(ValueError, match="equal shape"):
        ate(random_poses(4, seed=2), random_poses(5, seed=2))


def test_sim3_alignment_recovers_a_known_scale():
    rng = np.random.default_rng(3)
    est = rng.normal(size=(30, 3))
    rotation = Rotation.from_rotvec([0.5, 0.2, -0.9]).as_matrix()
    gt = 2.5 * est @ rotation.T + [1.0, 2.0, 3.0]
    r, t, s = align_rigid(est, gt, with_scale=True)
    assert s == pytest.approx(2.5, abs=1e-12)
    np.testing.assert_allclose(r, rotation, atol=1e-12)
    np.testing.assert_allclose(t, [1.0, 2.0, 3.0], atol=1e-12)
    # through ate: an estimate at half the scale is exact under Sim(3) and not under SE(3)
    gt_poses = random_poses(30, seed=3)
    est_poses = gt_poses.copy()
    est_poses[:, :3, 3] *= 0.5
    assert ate(est_poses, gt_poses, align="sim3").rmse < 1e-9
    assert ate(est_poses, gt_poses, align="sim3").scale == pytest.approx(2.0, abs=1e-9)
    assert ate(est_poses, gt_poses).rmse > 0.01


def test_alignment_never_returns_a_reflection():
    rng = np.random.default_rng(4)
    gt = rng.normal(size=(20, 3))
    mirrored = gt * [-1.0, 1.0, 1.0]
    r, _, _ = align_rigid(mirrored, gt)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("with_scale", [False, True])
def test_ate_agrees_with_evo_ape(with_scale):
    for seed in range(3):
        gt = random_poses(60, seed=10 + seed)
        est = rigid([0.1, 0.4, -0.2], [0.5, 0.1, -0.3]) @ gt
        est[:, :3, 3] *= 0.8 if with_scale else 1.0
        est[:, :3, 3] += np.random.default_rng(seed).normal(scale=0.05, size=(60, 3))
        ours = ate(est, gt, align="sim3" if with_scale else "se3")

        ref_path, est_path = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est))
        est_path.align(ref_path, correct_scale=with_scale)
        ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
        ape.process_data((ref_path, est_path))
        stats = ape.get_all_statistics()
        for ours_value, evo_key in [
            (ours.rmse, "rmse"),
            (ours.mean, "mean"),
            (ours.median, "median"),
            (ours.max, "max"),
            (ours.std, "std"),
        ]:
            assert ours_value == pytest.approx(stats[evo_key], abs=1e-6), evo_key
        np.testing.assert_allclose(ours.errors, ape.error, atol=1e-6)


def _noisy(gt: np.ndarray, seed: int) -> np.ndarray:
    """gt moved rigidly, then each pose disturbed by up to a few cm and degrees."""
    rng = np.random.default_rng(seed)
    est = rigid([0.1, 0.4, -0.2], [0.5, 0.1, -0.3]) @ gt
    for pose in est:
        pose[:3, :3] = Rotation.from_rotvec(rng.normal(scale=0.02, size=3)).as_matrix() @ pose[:3, :3]
    est[:, :3, 3] += rng.normal(scale=0.03, size=(len(gt), 3))
    return est


def test_rpe_agrees_with_evo_rpe():
    """evo_rpe's defaults: delta 1 frame, translation part; and the rotation angle in degrees."""
    for seed in range(3):
        gt = random_poses(50, seed=20 + seed)
        est = _noisy(gt, seed)
        ours = rpe(est, gt)
        ref_path, est_path = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est))
        for relation, value in [
            (evo_metrics.PoseRelation.translation_part, ours.trans_rmse),
            (evo_metrics.PoseRelation.rotation_angle_deg, ours.rot_rmse_deg),
        ]:
            metric = evo_metrics.RPE(relation, delta=1, delta_unit=evo_metrics.Unit.frames, all_pairs=False)
            metric.process_data((ref_path, est_path))
            assert value == pytest.approx(metric.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)
        assert ours.pairs == 49


def test_rpe_is_zero_for_a_rigidly_moved_trajectory_and_skips_invalid_frames():
    gt = random_poses(20, seed=3)
    moved = rigid([0.3, -0.2, 0.1], [1.0, 0.0, 2.0]) @ gt
    assert rpe(moved, gt).trans_rmse < 1e-9 and rpe(moved, gt).rot_rmse_deg < 1e-5
    gt[4] = np.nan
    assert rpe(moved, gt).pairs == 18  # the pair across the invalid frame joins frames 3 and 5
    with pytest.raises(ValueError, match="more than 1 frames"):
        rpe(moved[:1], gt[:1])


def test_ate_rotation_agrees_with_evo_ape_after_alignment():
    gt = random_poses(40, seed=7)
    est = _noisy(gt, 5)
    ours = ate_rotation_deg(est, gt, ate(est, gt))
    ref_path, est_path = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est))
    est_path.align(ref_path, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.rotation_angle_deg)
    ape.process_data((ref_path, est_path))
    assert ours == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-6)


def test_replica_traj_stores_opencv_and_round_trips(tmp_path):
    path = tmp_path / "traj.txt"
    write_replica_traj(path, np.eye(4)[None])
    np.testing.assert_allclose(np.loadtxt(path).reshape(4, 4), np.diag([1.0, -1.0, -1.0, 1.0]))

    poses = random_poses(7, seed=5)
    poses[4] = np.nan
    write_replica_traj(path, poses)
    stamps, read = read_trajectory(path)
    np.testing.assert_array_equal(stamps, np.arange(7))
    np.testing.assert_allclose(read[np.arange(7) != 4], poses[np.arange(7) != 4], atol=1e-10)
    assert np.isnan(read[4]).all()
    np.testing.assert_allclose(np.loadtxt(path)[0].reshape(4, 4), poses[0] @ CV_TO_GL, atol=1e-10)


def test_tum_trajectory_stores_opencv_and_round_trips(tmp_path):
    path = tmp_path / "trajectory.txt"
    write_tum_trajectory(path, np.eye(4)[None], np.array([0.0]))
    row = np.loadtxt(path)
    # the OpenGL identity camera is the OpenCV camera turned 180 degrees about x: q = (+-1, 0, 0, 0) xyzw
    np.testing.assert_allclose(row[:4], [0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(np.abs(row[4:]), [1, 0, 0, 0], atol=1e-12)

    poses = random_poses(6, seed=6)
    poses[2] = np.nan
    stamps = np.array([1305031102.175304, 1305031102.211214, 1.5, 2.25, 3.0, 4.125])
    write_tum_trajectory(path, poses, stamps)
    read_stamps, read = read_trajectory(path)
    np.testing.assert_allclose(read_stamps, stamps, atol=1e-6)
    keep = np.arange(6) != 2
    np.testing.assert_allclose(read[keep], poses[keep], atol=1e-8)
    assert np.isnan(read[2]).all()


def test_tum_reader_converts_a_hand_written_line(tmp_path):
    path = tmp_path / "groundtruth.txt"
    # OpenCV camera rotated +90 degrees about z (q = (0, 0, sin 45, cos 45)), at (1, 2, 3)
    s = np.sqrt(0.5)
    path.write_text(f"# ground truth trajectory\n# timestamp tx ty tz qx qy qz qw\n10.5 1 2 3 0 0 {s} {s}\n")
    stamps, c2w = read_trajectory(path)
    cv = np.array([[0.0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])
    np.testing.assert_array_equal(stamps, [10.5])
    np.testing.assert_allclose(c2w[0], cv @ np.diag([1.0, -1, -1, 1]), atol=1e-12)


@pytest.mark.parametrize(
    "content, message",
    [
        ("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n", "line 2: 7 values, but earlier lines have 8"),
        ("# header\n0 0 0 0 0 0\n", "line 2: 6 values; expected 8"),
        ("0 0 0 0 0 0 0 1\n1 0 0 x 0 0 0 1\n", "line 2: not a number"),
        ("# only a comment\n\n", "holds no poses"),
        ("0 0 0 0 0 0 0 0\n", "zero quaternion"),
    ],
)
def test_malformed_trajectory_names_file_and_line(tmp_path, content, message):
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(ValueError, match=message) as info:
        read_trajectory(path)
    assert str(path) in str(info.value)


def test_match_frames_by_index_and_by_nearest_timestamp():
    rows, frames = match_frames(np.array([0.0, 2.0, 5.0]), n_frames=6)
    np.testing.assert_array_equal(rows, [0, 1, 2])
    np.testing.assert_array_equal(frames, [0, 2, 5])

    frame_times = np.array([100.00, 100.10, 100.20, 100.30])
    stamps = np.array([100.005, 100.119, 100.215, 100.205, 100.50])
    rows, frames = match_frames(stamps, n_frames=4, frame_timestamps=frame_times)
    # 100.119 is 19 ms from frame 1: kept; two rows near frame 2: the closer (100.205) wins; 100.50 matches none
    np.testing.assert_array_equal(frames, [0, 1, 2])
    np.testing.assert_array_equal(rows, [0, 1, 3])

    rows, frames = match_frames(np.array([5.001]), n_frames=1, frame_timestamps=np.array([5.0]))
    np.testing.assert_array_equal(frames, [0])

    with pytest.raises(ValueError, match="no timestamps"):
        match_frames(np.array([0.5, 1.5]), n_frames=4)
    with pytest.raises(ValueError, match="within 0.02 s"):
        match_frames(np.array([200.0]), n_frames=4, frame_timestamps=frame_times)


@pytest.mark.parametrize("align_origin", [False, True])
def test_ate_without_a_fit_agrees_with_evo_ape_and_its_align_origin(align_origin):
    gt = random_poses(40, seed=21)
    est = rigid([0.2, -0.1, 0.3], [0.3, -0.2, 0.1]) @ gt
    est[:, :3, 3] += np.random.default_rng(5).normal(scale=0.03, size=(40, 3))
    ours = ate(est, gt, align="none", align_origin=align_origin)

    ref_path, est_path = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(est))
    if align_origin:
        est_path.align_origin(ref_path)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref_path, est_path))
    np.testing.assert_allclose(ours.errors, ape.error, atol=1e-9)
    assert ours.rmse == pytest.approx(ape.get_statistic(evo_metrics.StatisticsType.rmse), abs=1e-9)
    with pytest.raises(ValueError, match="align_origin replaces the se3 fit"):
        ate(est, gt, align="se3", align_origin=True)
