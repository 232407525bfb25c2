"""The heat maps' per-vertex distances (engine.metrics.evaluate.ReconstructionScore) and their PLY files."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from tests.support.room import camera_loop, make_sequence

from engine.mesh.cull import CULL_MAX_EDGE_M
from engine.mesh.distance_map import DistanceMap, read_distance_map
from engine.metrics.evaluate import ReconstructionScore
from engine.metrics.trajectory import write_tum_trajectory
from engine.artifacts import ARTIFACTS
from engine.pipeline import evaluate_external


def square(half: float, height: float, centre_vertex: bool = False) -> trimesh.Trimesh:
    corners = [[-half, -half, height], [half, -half, height], [half, half, height], [-half, half, height]]
    if not centre_vertex:
        return trimesh.Trimesh(corners, [[0, 1, 2], [0, 2, 3]], process=False)
    return trimesh.Trimesh([*corners, [0, 0, height]], [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]], process=False)


def test_distances_of_a_small_square_above_a_large_one_are_the_hand_computed_ones():
    # the reconstruction: a 1 m square 2 cm above the 2 m ground-truth square, both centred on the z axis
    score = ReconstructionScore({}, scored=square(0.5, 0.02), ground_truth=square(1.0, 0.0, centre_vertex=True))
    accuracy = score.accuracy_map()
    assert accuracy.distances == pytest.approx([0.02] * 4, abs=1e-6)  # each corner straight above the plane
    completion = score.completion_map()
    # a ground-truth corner (1, 1, 0) is nearest the reconstruction's corner (0.5, 0.5, 0.02); the centre is 2 cm below
    corner = math.sqrt(0.5**2 + 0.5**2 + 0.02**2)
    assert completion.distances == pytest.approx([corner] * 4 + [0.02], abs=1e-6)
    assert np.array_equal(completion.faces, score.ground_truth.faces)


def test_a_distance_map_reads_back_and_opens_in_other_ply_readers(tmp_path):
    mesh = trimesh.creation.icosphere(subdivisions=2)
    written = DistanceMap(mesh.vertices, mesh.faces, np.linspace(0.0, 0.1, len(mesh.vertices)))
    written.write_ply(tmp_path / "map.ply")
    back = read_distance_map(tmp_path / "map.ply")
    assert np.allclose(back.vertices, mesh.vertices, atol=1e-6)
    assert np.array_equal(back.faces, mesh.faces)
    assert np.allclose(back.distances, written.distances, atol=1e-7)
    other = trimesh.load(tmp_path / "map.ply", process=False)
    assert len(other.faces) == len(mesh.faces) and np.allclose(other.vertices, mesh.vertices, atol=1e-6)
    (tmp_path / "plain.ply").write_bytes(trimesh.exchange.ply.export_ply(mesh))
    with pytest.raises(ValueError, match="not a distance map"):
        read_distance_map(tmp_path / "plain.ply")


def test_evaluation_writes_both_maps_of_the_meshes_as_scored(tmp_path):
    sequence = make_sequence(tmp_path)
    # the ground truth: the room's walls and a 40 cm box 15 cm above the floor, beyond ICP's 10 cm reach;
    # walls as fine as culling splits them (CULL_MAX_EDGE_M), so ICP pairs every vertex with itself
    walls = trimesh.creation.box(extents=(4.0, 2.5, 3.0)).subdivide_to_size(CULL_MAX_EDGE_M)
    box = trimesh.creation.box(extents=(0.4, 0.4, 0.4)).subdivide_to_size(0.2)
    box.apply_translation((0.0, -0.9, 0.0))
    gt = trimesh.util.concatenate([walls, box])
    gt.export(sequence.gt_mesh_path)
    walls.export(tmp_path / "walls.ply")  # the reconstruction: the walls only
    write_tum_trajectory(tmp_path / "traj.txt", camera_loop(16), np.arange(16, dtype=float))
    out = evaluate_external(sequence, tmp_path / "walls.ply", tmp_path / "traj.txt", tmp_path / "out")
    assert out.files["accuracy_map"] == tmp_path / "out" / ARTIFACTS["accuracy_map"].filename

    accuracy = read_distance_map(out.files["accuracy_map"])
    assert 0 < len(accuracy.vertices) < len(walls.vertices)  # the walls culled to what the cameras see
    assert accuracy.distances.max() < 1e-4  # every wall vertex lies on the ground truth

    completion = read_distance_map(out.files["completion_map"])
    assert np.allclose(completion.vertices, gt.vertices, atol=1e-6)  # the uncut ground truth (paper protocol)
    seen = trimesh.Trimesh(accuracy.vertices, accuracy.faces, process=False)
    # the walls the cameras saw are in the reconstruction (distance 0), the box is not: each of its vertices
    # is as far from the reconstruction as from the nearest of 400k samples on it (about 1 cm apart)
    seen_walls = cKDTree(seen.vertices).query(gt.vertices)[0] < 1e-5
    assert seen_walls.sum() > 100 and completion.distances[seen_walls].max() < 1e-4
    in_box = np.abs(gt.vertices - [0.0, -0.9, 0.0]).max(axis=1) < 0.21
    samples, _ = trimesh.sample.sample_surface(seen, 400_000, seed=np.random.default_rng(0))
    nearest_sample = cKDTree(samples).query(gt.vertices[in_box])[0]
    assert nearest_sample.min() > 0.1
    assert np.all(completion.distances[in_box] <= nearest_sample + 1e-6)
    assert np.all(completion.distances[in_box] > nearest_sample - 0.01)

    plot = json.loads(out.files["trajectory_plot"].read_text())
    assert plot["camera"] == {"width": 32, "height": 24, "fx": 20.0, "fy": 20.0}
    assert plot["keyframes"] == []  # another system's trajectory names no keyframes
