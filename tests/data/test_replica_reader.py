import json

import imageio.v3 as iio
import numpy as np
import pytest
from tests.support.rgbd import SMALL_K, coded_depths, flat_colours, random_poses

from engine.data import DatasetError, open_sequence
from engine.data.replica import PUBLISHED_INTRINSICS, open_replica
from engine.data.writers import write_replica

N = 3


def make_scene(tmp_path, c2ws=None, scene="room0"):
    h, w = SMALL_K.height, SMALL_K.width
    c2ws = random_poses(N) if c2ws is None else c2ws
    mesh = tmp_path / "mesh_src.ply"
    mesh.write_text("ply\n")
    scene_dir = write_replica(
        tmp_path / "Replica", scene, flat_colours(N, h, w), coded_depths(N, h, w, 6553.5), c2ws, SMALL_K, mesh_path=mesh
    )
    return scene_dir, c2ws


def test_replica_round_trip(tmp_path):
    scene_dir, c2ws = make_scene(tmp_path)
    seq = open_sequence(scene_dir)
    assert seq.format == "replica" and seq.name == "room0" and len(seq) == N
    assert seq.intrinsics == SMALL_K  # exactly as written, cx 7.5 / cy 5.75 not floored
    np.testing.assert_allclose(seq.gt_poses, c2ws, atol=1e-12)
    assert seq.gt_mesh_path == tmp_path / "Replica" / "room0_mesh.ply"
    # the benchmark's room0 box (its Replica config, not Co-SLAM's)
    np.testing.assert_array_equal(seq.bound, [[-2.9, 8.9], [-3.2, 5.5], [-3.5, 3.3]])
    expected_depth = coded_depths(N, 12, 16, 6553.5)
    for i, frame in enumerate(seq):
        assert frame.rgb.shape == (12, 16, 3) and frame.rgb.dtype == np.float32
        np.testing.assert_allclose(frame.rgb, flat_colours(N, 12, 16)[i] / 255.0, atol=2 / 255)
        np.testing.assert_allclose(frame.depth, expected_depth[i], rtol=1e-6)
        np.testing.assert_allclose(frame.c2w, c2ws[i], atol=1e-12)


def test_traj_txt_is_opencv_row_major(tmp_path):
    gl = np.eye(4)
    gl[:3, 3] = [1.0, 2.0, 3.0]
    scene_dir, _ = make_scene(tmp_path, c2ws=np.stack([gl] * N))
    first = [float(v) for v in (scene_dir / "traj.txt").read_text().splitlines()[0].split()]
    # an identity-rotation OpenGL camera is the OpenCV camera with y and z negated
    assert first == [1, 0, 0, 1, 0, -1, 0, 2, 0, 0, -1, 3, 0, 0, 0, 1]


def test_invalid_pose_stays_nan(tmp_path):
    c2ws = random_poses(N)
    c2ws[1, 0, 0] = np.inf
    scene_dir, _ = make_scene(tmp_path, c2ws=c2ws)
    seq = open_replica(scene_dir)
    assert seq.valid.tolist() == [True, False, True]
    assert np.isnan(seq.gt_poses[1]).all()
    assert seq[1].c2w is None


def test_published_intrinsics_without_cam_params(tmp_path):
    scene_dir, _ = make_scene(tmp_path)
    (scene_dir.parent / "cam_params.json").unlink()
    with pytest.raises(DatasetError, match=r"frame000000\.jpg.*1200x680"):
        open_replica(scene_dir)
    assert PUBLISHED_INTRINSICS.cx == 599.5 and PUBLISHED_INTRINSICS.cy == 339.5


def test_unequal_counts_name_the_sources(tmp_path):
    scene_dir, _ = make_scene(tmp_path)
    (scene_dir / "results" / "depth000002.png").unlink()
    with pytest.raises(DatasetError, match=r"unequal frame counts: 3 in .*frame\*\.jpg, 2 in .*depth\*\.png"):
        open_replica(scene_dir)


def test_malformed_traj_line(tmp_path):
    scene_dir, _ = make_scene(tmp_path)
    lines = (scene_dir / "traj.txt").read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:15])
    (scene_dir / "traj.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=r"traj\.txt, line 2: expected 16 numbers"):
        open_replica(scene_dir)


def test_unreadable_and_missized_images(tmp_path):
    scene_dir, _ = make_scene(tmp_path)
    (scene_dir / "results" / "frame000001.jpg").write_bytes(b"not a jpeg")
    iio.imwrite(scene_dir / "results" / "depth000002.png", np.zeros((6, 8), np.uint16))
    seq = open_replica(scene_dir)
    with pytest.raises(DatasetError, match=r"frame000001\.jpg: unreadable image"):
        seq[1]
    with pytest.raises(DatasetError, match=r"depth000002\.png: depth image is 8x6 .* 16x12"):
        seq[2]


def test_missing_folder_and_bad_cam_params(tmp_path):
    with pytest.raises(DatasetError, match=r"room9/results: folder is missing"):
        open_replica(tmp_path / "room9")
    scene_dir, _ = make_scene(tmp_path)
    params = scene_dir.parent / "cam_params.json"
    camera = json.loads(params.read_text())["camera"]
    del camera["fx"]
    params.write_text(json.dumps({"camera": camera}))
    with pytest.raises(DatasetError, match=r"cam_params\.json: .*'fx'"):
        open_replica(scene_dir)


def test_writer_refuses_other_intrinsics_in_a_shared_root(tmp_path):
    make_scene(tmp_path)
    params_before = (tmp_path / "Replica" / "cam_params.json").read_text()
    other = SMALL_K.__class__(16, 12, 20.0, 20.0, 8.0, 6.0)
    with pytest.raises(ValueError, match="cam_params.json holds other intrinsics"):
        write_replica(
            tmp_path / "Replica",
            "room1",
            flat_colours(1, 12, 16),
            coded_depths(1, 12, 16, 6553.5),
            random_poses(1),
            other,
        )
    assert (tmp_path / "Replica" / "cam_params.json").read_text() == params_before
