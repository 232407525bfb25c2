"""generate_scene end to end: the written scenes open with the ordinary readers and agree with the mesh."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
import trimesh

from engine.data import open_sequence
from engine.data.synthetic import generate_scene
from engine.data.synthetic.noise import FOCAL_BASELINE, SUBPIXEL, depth_sigma

from tests.support.synthetic import FRAMES, SEED, SIZE, back_project, mesh_distance


def _digest(folder) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_lab_replica_opens_with_the_written_poses_and_camera(lab_replica):
    path, expected = lab_replica
    sequence = open_sequence(path)
    assert sequence.format == "replica" and len(sequence) == FRAMES
    assert sequence.intrinsics == expected.intrinsics
    # 90 deg horizontal field of view: fx = (W / 2) / tan(45 deg); principal point at the image centre
    assert (sequence.intrinsics.fx, sequence.intrinsics.cx, sequence.intrinsics.cy) == (32.0, 32.0, 24.0)
    np.testing.assert_allclose(sequence.gt_poses, expected.c2ws, rtol=0, atol=1e-12)
    assert sequence.gt_mesh_path == path.parent / f"{path.name}_mesh.ply"
    frame = sequence[5]
    np.testing.assert_allclose(frame.depth, expected.depths[5], atol=0.5 / 6553.5 + 1e-6)
    mse = np.mean((frame.rgb - expected.rgbs[5] / 255.0) ** 2)
    assert 10 * np.log10(1 / mse) > 22  # JPEG of a texture this fine at 64x48 (about 33 dB at 320x240)


def test_lab_depth_lies_on_the_ground_truth_mesh(lab_replica):
    path, _ = lab_replica
    sequence = open_sequence(path)
    for i in (0, 4, 9):
        frame = sequence[i]
        assert (frame.depth > 0).all()  # a closed room: every ray hits something
        points = back_project(frame.depth, frame.c2w, sequence.intrinsics)
        assert mesh_distance(sequence.gt_mesh_path, points).max() < 1e-3


def test_lab_mesh_is_z_up_with_vertex_colours(lab_replica):
    path, expected = lab_replica
    mesh = trimesh.load(path.parent / f"{path.name}_mesh.ply", process=False)
    low, high = mesh.bounds
    assert low[2] == pytest.approx(0.0, abs=1e-9) and 2.5 <= high[2] <= 2.8  # floor at z = 0, ceiling above
    assert 4.6 <= high[0] - low[0] <= 5.4 and 3.7 <= high[1] - low[1] <= 4.3
    colours = mesh.visual.vertex_colors[:, :3].astype(float)
    assert colours.std(axis=0).min() > 20  # textured, not one flat colour
    camera_up = expected.c2ws[:, :3, 1]
    assert (camera_up[:, 2] > 0.8).all()  # the cameras are upright in a Z-up world


def test_practical_neuralrgbd_opens_with_noisy_input_and_clean_depth(practical_neuralrgbd):
    path, expected = practical_neuralrgbd
    sequence = open_sequence(path)
    assert sequence.format == "neuralrgbd" and len(sequence) == FRAMES
    assert sequence.intrinsics == expected.intrinsics
    assert sequence.intrinsics.fx == pytest.approx(32 / np.tan(np.radians(30)), abs=1e-6)  # 60 deg
    np.testing.assert_allclose(sequence.gt_poses, expected.c2ws, rtol=0, atol=1e-12)
    for i in (0, 7):
        frame = sequence[i]
        np.testing.assert_allclose(frame.clean_depth, expected.clean_depths[i], atol=0.5e-3 + 1e-6)
        np.testing.assert_allclose(frame.depth, expected.depths[i], atol=0.5e-3 + 1e-6)
        points = back_project(frame.clean_depth, frame.c2w, sequence.intrinsics)
        assert mesh_distance(sequence.gt_mesh_path, points).max() < 1e-3
    # Y up: the floor is the lowest y, and the cameras' up vectors point along +y
    vertices = trimesh.load(sequence.gt_mesh_path, process=False).vertices
    assert vertices[:, 1].min() == pytest.approx(0.0, abs=1e-9) and 2.5 <= vertices[:, 1].max() <= 2.8
    assert (expected.c2ws[:, 1, 1] > 0.8).all()


def test_practical_depth_has_holes_and_noise_of_the_modelled_size(practical_neuralrgbd):
    _, sequence = practical_neuralrgbd
    clean, noisy = np.stack(sequence.clean_depths), np.stack(sequence.depths)
    assert (clean > 0).all()
    dropped = noisy == 0
    assert 0.01 < dropped.mean() < 0.4
    assert (dropped[clean > 4.0]).all()  # beyond the far range
    measured = ~dropped
    z = clean[measured]
    step = z**2 / (SUBPIXEL * FOCAL_BASELINE)  # disparity quantisation step at depth z
    normalised = (noisy[measured] - z) / np.sqrt(depth_sigma(z) ** 2 + step**2 / 12)
    assert 0.85 < normalised.std() < 1.15
    assert abs(normalised.mean()) < 0.1
    assert (noisy[measured] != clean[measured]).mean() > 0.9


def test_same_seed_gives_identical_files(lab_replica, practical_neuralrgbd, tmp_path):
    lab = generate_scene(tmp_path / "lab", "lab", FRAMES, *SIZE, seed=SEED, fmt="replica", progress=False)
    assert _digest(lab.parent) == _digest(lab_replica[0].parent)
    practical = generate_scene(
        tmp_path / "practical", "practical", FRAMES, *SIZE, seed=SEED, fmt="neuralrgbd", progress=False
    )
    assert _digest(practical) == _digest(practical_neuralrgbd[0])  # the sensor noise too


def test_another_seed_gives_other_files(practical_neuralrgbd, tmp_path):
    other = generate_scene(
        tmp_path / "other", "practical", FRAMES, *SIZE, seed=SEED + 1, fmt="neuralrgbd", progress=False
    )
    digest, other_digest = _digest(practical_neuralrgbd[0]), _digest(other)
    assert other_digest.keys() == digest.keys()
    assert all(
        other_digest[name] != digest[name]
        for name in ("gt_mesh.ply", "poses.txt", "images/img0.png", "depth_filtered/depth0.png")
    )


def test_same_seed_gives_the_same_room_for_both_kinds(lab_replica, practical_neuralrgbd):
    lab, practical = lab_replica[1], practical_neuralrgbd[1]
    # the lab scene was written Z up, the practical one Y up: (x, y, z) -> (x, z, -y)
    np.testing.assert_allclose(practical.mesh.vertices, lab.mesh.vertices[:, [0, 2, 1]] * [1, 1, -1], atol=1e-12)
    np.testing.assert_array_equal(practical.mesh.colors, lab.mesh.colors)
    assert not np.allclose(lab.c2ws, practical.c2ws)


@pytest.mark.parametrize(
    "change, argument",
    [
        ({"kind": "office"}, "kind"),
        ({"fmt": "tum"}, "fmt"),
        ({"frames": 1}, "frames"),
        ({"frames": 2.5}, "frames"),
        ({"width": 0}, "width"),
        ({"height": True}, "height"),
        ({"seed": -1}, "seed"),
    ],
)
def test_bad_arguments_are_refused_naming_the_argument(tmp_path, change, argument):
    arguments = (
        dict(out=tmp_path / "out", kind="lab", frames=4, width=32, height=24, seed=0, fmt="replica", progress=False)
        | change
    )
    with pytest.raises(ValueError, match=rf"^{argument} must be"):
        generate_scene(**arguments)
    assert not (tmp_path / "out").exists()


def test_existing_output_is_refused_and_left_untouched(lab_replica, practical_neuralrgbd):
    for _path, fmt, kind, out in (
        (lab_replica[0], "replica", "lab", lab_replica[0].parent),
        (practical_neuralrgbd[0], "neuralrgbd", "practical", practical_neuralrgbd[0]),
    ):
        before = _digest(out)
        with pytest.raises(ValueError, match="nothing was changed"):
            generate_scene(out, kind, FRAMES, *SIZE, seed=SEED, fmt=fmt, progress=False)
        assert _digest(out) == before


def test_replica_root_with_another_camera_is_refused_before_any_work(lab_replica):
    root = lab_replica[0].parent
    before = _digest(root)
    with pytest.raises(ValueError, match="cam_params.json holds another camera"):
        generate_scene(root, "practical", FRAMES, *SIZE, seed=SEED, fmt="replica", progress=False)
    assert _digest(root) == before
    assert not [p for p in root.iterdir() if p.name.startswith(".")]  # no staging folder left behind
