import numpy as np
import pytest
from tests.support.rgbd import SMALL_K, coded_depths, flat_colours, random_poses

from engine.data import DatasetError, open_sequence
from engine.data.scannet import open_scannet
from engine.data.sequence import CV_TO_GL
from engine.data.writers import write_scannet

N = 11  # 10.jpg must sort after 9.jpg


def make_scene(tmp_path, c2ws=None, name="scene0059_00"):
    c2ws = random_poses(N, seed=5) if c2ws is None else c2ws
    colour = flat_colours(N, 24, 32)  # twice the depth size, as ScanNet's 1296x968 colour vs 640x480 depth
    scene_dir = write_scannet(tmp_path / name, colour, coded_depths(N, 12, 16, 1000.0), c2ws, SMALL_K)
    return scene_dir, c2ws


def test_scannet_resize_crop_and_intrinsics(tmp_path):
    scene_dir, c2ws = make_scene(tmp_path)
    seq = open_sequence(scene_dir, crop_edge=2)
    assert seq.format == "scannet" and len(seq) == N
    k = seq.intrinsics
    assert (k.width, k.height) == (12, 8)
    assert (k.fx, k.fy, k.cx, k.cy) == (SMALL_K.fx, SMALL_K.fy, SMALL_K.cx - 2, SMALL_K.cy - 2)
    np.testing.assert_allclose(seq.gt_poses, c2ws, atol=1e-12)
    np.testing.assert_array_equal(seq.bound, [[-0.3, 7.4], [-0.3, 9.0], [-0.3, 3.0]])
    for i in (2, 9, 10):
        frame = seq[i]
        assert frame.rgb.shape == (8, 12, 3) and frame.depth.shape == (8, 12)
        np.testing.assert_allclose(frame.depth, coded_depths(N, 12, 16, 1000.0)[i][2:10, 2:14], rtol=1e-6)
        np.testing.assert_allclose(
            frame.rgb, np.broadcast_to(flat_colours(N, 1, 1)[i] / 255.0, (8, 12, 3)), atol=2 / 255
        )


def test_default_crop_edge_is_ten(tmp_path):
    h, w = 24, 28
    k = SMALL_K.__class__(w, h, 20.0, 21.0, 14.25, 12.5)
    scene_dir = write_scannet(
        tmp_path / "scene0000_00", flat_colours(2, h, w), coded_depths(2, h, w, 1000.0), random_poses(2), k
    )
    seq = open_scannet(scene_dir)
    assert (seq.intrinsics.width, seq.intrinsics.height, seq.intrinsics.cx, seq.intrinsics.cy) == (8, 4, 4.25, 2.5)
    assert seq[0].depth.shape == (4, 8)


def test_pose_files_are_opencv_and_inf_is_invalid(tmp_path):
    c2ws = random_poses(N, seed=5)
    c2ws[3] = np.nan
    scene_dir, _ = make_scene(tmp_path, c2ws=c2ws)
    on_disk = np.loadtxt(scene_dir / "pose" / "0.txt")
    np.testing.assert_allclose(on_disk, c2ws[0] @ CV_TO_GL, atol=1e-12)
    assert np.isneginf(np.loadtxt(scene_dir / "pose" / "3.txt")).all()
    seq = open_scannet(scene_dir, crop_edge=0)
    assert not seq.valid[3] and seq.valid.sum() == N - 1 and seq[3].c2w is None


def test_frames_layout_and_mismatches(tmp_path):
    scene_dir, _ = make_scene(tmp_path / "scans")
    nested = tmp_path / "nested" / "scene0000_00"
    (nested).mkdir(parents=True)
    scene_dir.rename(nested / "frames")
    assert len(open_sequence(nested, crop_edge=0)) == N  # NICE-SLAM's <scene>/frames/ layout

    scene_dir, _ = make_scene(tmp_path / "b")
    (scene_dir / "pose" / "10.txt").rename(scene_dir / "pose" / "12.txt")
    with pytest.raises(DatasetError, match=r"frame numbers do not line up: .*10\.jpg, .*10\.png and .*12\.txt"):
        open_scannet(scene_dir, crop_edge=0)
    (scene_dir / "pose" / "12.txt").unlink()
    with pytest.raises(DatasetError, match=r"unequal frame counts: 11 in .*color, 11 in .*depth, 10 in .*pose"):
        open_scannet(scene_dir, crop_edge=0)

    scene_dir, _ = make_scene(tmp_path / "c")
    good_pose = (scene_dir / "pose" / "4.txt").read_text()
    (scene_dir / "pose" / "4.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n")
    with pytest.raises(DatasetError, match=r"4\.txt: expected 4 lines of 4 numbers"):
        open_scannet(scene_dir, crop_edge=0)
    (scene_dir / "pose" / "4.txt").write_text(good_pose)
    with pytest.raises(DatasetError, match=r"crop_edge 6 must be >= 0"):
        open_scannet(scene_dir, crop_edge=6)
    (scene_dir / "color" / "frame.jpg").write_bytes(b"")
    with pytest.raises(DatasetError, match=r"frame\.jpg: expected an integer file name"):
        open_scannet(scene_dir)
