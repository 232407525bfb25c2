import numpy as np
import pytest
from tests.support.rgbd import SMALL_K, flat_colours, random_poses

from engine.data import DatasetError, open_sequence
from engine.data.tum import associate, detect_camera, nearest, open_tum
from engine.data.writers import write_tum


def test_association_on_hand_made_timestamps():
    rgb = np.array([0.0, 0.01, 0.05, 0.10, 0.20, 0.30])
    depth = np.array([0.0, 0.06, 0.11, 0.30])
    gt = np.array([0.0, 0.04, 0.10, 0.19, 0.50])
    # 0.01 is within 1/32 s of 0.00 (dropped as a near-duplicate); 0.20's nearest depth is 0.09 s away;
    # 0.30's nearest ground truth is 0.11 s away
    assert associate(rgb, depth, gt).tolist() == [[0, 0, 0], [2, 1, 1], [3, 2, 2]]
    # a looser threshold admits both, and a lower frame rate thins more
    assert associate(rgb, depth, gt, max_dt=0.12).tolist() == [[0, 0, 0], [2, 1, 1], [3, 2, 2], [4, 2, 3], [5, 3, 3]]
    assert associate(rgb, depth, gt, frame_rate=12).tolist() == [[0, 0, 0], [3, 2, 2]]


def test_nearest_prefers_the_earlier_entry_on_a_tie():
    times = np.array([0.0, 1.0, 2.0])
    assert nearest(times, np.array([-5.0, 0.5, 0.6, 1.5, 9.0])).tolist() == [0, 0, 1, 1, 2]
    assert nearest(np.array([3.0]), np.array([0.0, 7.0])).tolist() == [0, 0]


def test_detect_camera():
    assert detect_camera("rgbd_dataset_freiburg1_desk") == "fr1"
    assert detect_camera("fr2_xyz") == "fr2"
    assert detect_camera("rgbd_dataset_freiburg3_long_office_household") == "fr3"
    assert detect_camera("freiburg12") is None and detect_camera("frame1") is None


def write_small(seq_dir, n=3, gt_c2ws=None):
    times = [1.0 + 0.1 * i for i in range(n)]
    depth = [np.full((12, 16), 1.0 + 0.0002 * i) for i in range(n)]  # multiples of 1/5000 m
    gt_c2ws = random_poses(n, seed=9) if gt_c2ws is None else gt_c2ws
    return write_tum(
        seq_dir, flat_colours(n, 12, 16), depth, times, [t + 0.01 for t in times], gt_c2ws, [t - 0.02 for t in times]
    ), gt_c2ws


def test_small_sequence_with_explicit_camera(tmp_path):
    c2ws = random_poses(3, seed=9)
    c2ws[1] = np.nan
    seq_dir, _ = write_small(tmp_path / "my_recording", gt_c2ws=c2ws)
    with pytest.raises(DatasetError, match=r"my_recording: cannot tell the TUM camera .* pass intrinsics"):
        open_tum(seq_dir)
    seq = open_sequence(seq_dir, intrinsics=SMALL_K, crop_size=None, crop_edge=0)
    assert seq.format == "tum" and seq.intrinsics == SMALL_K and seq.bound is None
    np.testing.assert_allclose(seq.timestamps, [1.0, 1.1, 1.2])
    np.testing.assert_allclose(seq.gt_poses[[0, 2]], c2ws[[0, 2]], atol=1e-12)
    assert seq.valid.tolist() == [True, False, True] and seq[1].c2w is None
    frame = seq[2]
    assert frame.timestamp == pytest.approx(1.2)
    np.testing.assert_allclose(frame.depth, 1.0004, rtol=1e-6)
    np.testing.assert_array_equal(frame.rgb, flat_colours(3, 12, 16)[2] / np.float32(255))


def test_groundtruth_quaternion_is_xyzw_and_flipped(tmp_path):
    seq_dir, _ = write_small(tmp_path / "custom")
    # 90 degrees about z: qz = qw = sqrt(1/2), written by hand in TUM's "tx ty tz qx qy qz qw" order
    h = 0.5**0.5
    (seq_dir / "groundtruth.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw\n" + "".join(f"{t} 1 2 3 0 0 {h!r} {h!r}\n" for t in (0.98, 1.08, 1.18))
    )
    seq = open_tum(seq_dir, intrinsics=SMALL_K, crop_size=None, crop_edge=0)
    expected_gl = np.array([[0, 1, 0, 1], [1, 0, 0, 2], [0, 0, -1, 3], [0, 0, 0, 1]], dtype=float)
    np.testing.assert_allclose(seq.gt_poses[0], expected_gl, atol=1e-12)


def test_fr3_defaults_resize_and_crop(tmp_path):
    rows, cols = np.mgrid[0:480, 0:640]
    depth_units = rows * 100 + cols % 100 + 1
    name = "rgbd_dataset_freiburg3_long_office_household"
    write_tum(
        tmp_path / name,
        flat_colours(2, 480, 640),
        [depth_units / 5000.0] * 2,
        [5.0, 5.5],
        [5.0, 5.5],
        random_poses(2),
        [5.0, 5.5],
    )
    seq = open_sequence(tmp_path / name)
    k = seq.intrinsics
    # TUM fr3 camera scaled by 0.8 then shifted by the 8-pixel crop; unfloored (NICE-SLAM's effective values)
    assert (k.width, k.height) == (496, 368)
    assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((428.32, 431.36, 248.08, 190.08))
    np.testing.assert_array_equal(seq.bound, [[-6, 6], [-5, 6], [-1, 3]])
    np.testing.assert_array_equal(seq.extra["marching_cubes_bound"], [[-8, 7.5], [-7.5, 7.5], [-1, 3]])
    frame = seq[1]
    assert frame.rgb.shape == (368, 496, 3) and frame.depth.shape == (368, 496)
    out_r, out_c = np.mgrid[0:368, 0:496]
    nearest_units = depth_units[((out_r + 8) * 1.25).astype(int), ((out_c + 8) * 1.25).astype(int)]
    np.testing.assert_allclose(frame.depth, nearest_units / 5000.0, rtol=1e-6)
    np.testing.assert_allclose(frame.rgb, np.broadcast_to(flat_colours(2, 1, 1)[1] / 255.0, (368, 496, 3)), atol=1e-5)


def test_fr1_colour_is_undistorted(tmp_path):
    name = "rgbd_dataset_freiburg1_desk"
    write_tum(tmp_path / name, flat_colours(1, 480, 640), [np.ones((480, 640))], [0.0], [0.0], random_poses(1), [0.0])
    frame = open_tum(tmp_path / name, crop_size=None, crop_edge=0)[0]
    colour = flat_colours(1, 1, 1)[0][0, 0] / 255.0
    np.testing.assert_allclose(frame.rgb[255, 318], colour, atol=1e-5)
    # fr1's positive k1 pulls the corners' source pixels outside the image: they come out black
    np.testing.assert_array_equal(frame.rgb[0, 0], 0.0)
    np.testing.assert_array_equal(frame.depth, 1.0)  # depth is never undistorted


def test_bad_tum_files(tmp_path):
    seq_dir, _ = write_small(tmp_path / "custom")
    options = dict(intrinsics=SMALL_K, crop_size=None, crop_edge=0)
    good = (seq_dir / "rgb.txt").read_text()
    (seq_dir / "rgb.txt").write_text(good + "1.5\n")
    with pytest.raises(DatasetError, match=r"rgb\.txt, line 7: expected 'timestamp relative/path'"):
        open_tum(seq_dir, **options)
    (seq_dir / "rgb.txt").write_text(good)

    gt = (seq_dir / "groundtruth.txt").read_text()
    (seq_dir / "groundtruth.txt").write_text(gt + "2.0 1 2 3 0 0 0\n")
    with pytest.raises(DatasetError, match=r"groundtruth\.txt, line 7: expected 8 numbers"):
        open_tum(seq_dir, **options)
    (seq_dir / "groundtruth.txt").write_text("# far away in time\n100.0 0 0 0 0 0 0 1\n")
    with pytest.raises(DatasetError, match=r"no colour image in rgb\.txt has a depth image .* within 0\.08 s"):
        open_tum(seq_dir, **options)
    (seq_dir / "groundtruth.txt").unlink()
    with pytest.raises(DatasetError, match=r"groundtruth\.txt: file is missing"):
        open_tum(seq_dir, **options)
