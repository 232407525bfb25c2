import imageio.v3 as iio
import numpy as np
import pytest
from tests.support.rgbd import coded_depths, flat_colours, random_poses

from engine.data import DatasetError, Intrinsics, open_sequence
from engine.data.neuralrgbd import open_neuralrgbd
from engine.data.writers import write_neuralrgbd

K = Intrinsics(width=16, height=12, fx=13.856406460551018, fy=13.856406460551018, cx=8.0, cy=6.0)
N = 12  # more than 10 frames: img10 must come after img9, not after img1


def make_scene(tmp_path, c2ws=None, clean=True):
    depths = coded_depths(N, 12, 16, 1000.0)
    clean_depths = [d + 0.5 for d in depths] if clean else None
    mesh = tmp_path / "mesh_src.ply"
    mesh.write_text("ply\n")
    c2ws = random_poses(N, seed=3) if c2ws is None else c2ws
    scene_dir = write_neuralrgbd(
        tmp_path / "breakfast_room", flat_colours(N, 12, 16), depths, c2ws, K, clean_depths=clean_depths, mesh_path=mesh
    )
    return scene_dir, c2ws, depths


def test_neuralrgbd_round_trip_in_natural_order(tmp_path):
    scene_dir, c2ws, depths = make_scene(tmp_path)
    seq = open_sequence(scene_dir)
    assert seq.format == "neuralrgbd" and len(seq) == N
    assert seq.intrinsics == K  # focal as written (not floored), principal point at W/2, H/2
    np.testing.assert_array_equal(seq.gt_poses, c2ws)  # already OpenGL: no flip, full precision
    assert seq.gt_mesh_path == scene_dir / "gt_mesh.ply"
    np.testing.assert_array_equal(seq.bound, [[-2.4, 2.0], [-0.6, 2.9], [-1.8, 3.1]])
    for i in (1, 2, 9, 10, 11):
        frame = seq[i]
        np.testing.assert_allclose(frame.depth, depths[i], rtol=1e-6)  # input depth: depth_filtered/
        np.testing.assert_allclose(frame.clean_depth, depths[i] + 0.5, rtol=1e-6)  # clean depth: depth/
        np.testing.assert_array_equal(frame.rgb, flat_colours(N, 12, 16)[i] / np.float32(255))  # PNG: exact
        np.testing.assert_array_equal(frame.c2w, c2ws[i])


def test_nan_blocks_are_invalid_not_identity(tmp_path):
    c2ws = random_poses(N, seed=3)
    c2ws[4] = np.nan
    scene_dir, _, _ = make_scene(tmp_path, c2ws=c2ws, clean=False)
    assert "nan nan nan nan" in (scene_dir / "poses.txt").read_text()
    seq = open_neuralrgbd(scene_dir)
    assert seq.valid.sum() == N - 1 and not seq.valid[4]
    assert seq[4].c2w is None and seq[4].clean_depth is None


def test_writer_requires_one_focal_and_centred_principal_point(tmp_path):
    off_centre = Intrinsics(16, 12, 13.0, 13.0, 7.5, 6.0)
    with pytest.raises(ValueError, match=r"fx == fy and \(cx, cy\) == \(8.0, 6.0\)"):
        write_neuralrgbd(
            tmp_path / "s", flat_colours(1, 12, 16), coded_depths(1, 12, 16, 1000.0), random_poses(1), off_centre
        )


def test_bad_inputs_name_the_file(tmp_path):
    scene_dir, _, _ = make_scene(tmp_path)
    poses = scene_dir / "poses.txt"
    good = poses.read_text()
    poses.write_text(good.replace(good.splitlines()[5], "1.0 abc 0.0 0.0", 1))
    with pytest.raises(DatasetError, match=r"poses\.txt, line 6: expected 4 numbers"):
        open_neuralrgbd(scene_dir)
    poses.write_text("\n".join(good.splitlines()[:-2]) + "\n")
    with pytest.raises(DatasetError, match=r"poses\.txt: found 46 pose lines; expected 4 lines"):
        open_neuralrgbd(scene_dir)
    poses.write_text(good)

    (scene_dir / "focal.txt").write_text("554.2 554.2\n")
    with pytest.raises(DatasetError, match=r"focal\.txt: expected exactly one number"):
        open_neuralrgbd(scene_dir)
    (scene_dir / "focal.txt").write_text(f"{K.fx!r}\n")

    iio.imwrite(scene_dir / "depth_filtered" / "depth0.png", np.zeros((12, 15), np.uint16))
    with pytest.raises(DatasetError, match=r"depth0\.png: depth is 15x12 .* colour image .*img0\.png is 16x12"):
        open_neuralrgbd(scene_dir)

    (scene_dir / "depth" / "depth11.png").unlink()
    with pytest.raises(DatasetError, match=r"unequal frame counts: .* 11 in .*breakfast_room/depth\b"):
        open_neuralrgbd(scene_dir)
