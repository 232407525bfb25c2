import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from engine.metrics.reconstruction import evaluate_reconstruction, icp_align


def room() -> trimesh.Trimesh:
    """A 4 x 3 x 2.5 m box with a table-sized box inside, finely tessellated (ICP works on vertices)."""
    walls = trimesh.creation.box(extents=(4.0, 3.0, 2.5)).subdivide_to_size(0.25)
    table = trimesh.creation.box(extents=(1.0, 0.6, 0.8)).subdivide_to_size(0.25)
    table.apply_translation((0.8, -0.5, -0.85))
    return trimesh.util.concatenate([walls, table])


def test_mesh_against_itself_surface_mode_is_exact():
    mesh = room()
    metrics = evaluate_reconstruction(mesh, mesh, n_samples=20_000, mode="surface")
    assert metrics["acc_cm"] < 1e-4 and metrics["comp_cm"] < 1e-4  # float32 ray-casting round-off only
    assert metrics["comp_ratio"] == 100.0
    assert metrics["precision"] == metrics["recall"] == metrics["fscore"] == 100.0


def test_mesh_against_itself_points_mode_has_a_sampling_floor():
    # the reference implementation's protocol: 200k samples per mesh, nearest sample of the other set
    mesh = room()
    metrics = evaluate_reconstruction(mesh, mesh, n_samples=200_000, mode="points")
    print(
        f"points-mode sampling floor on a {mesh.area:.1f} m^2 room at 200k samples: "
        f"Acc {metrics['acc_cm']:.3f} cm, Comp {metrics['comp_cm']:.3f} cm"
    )
    # independent samples never coincide, so the floor is positive; about 1 cm at room scale
    assert 0.3 < metrics["acc_cm"] < 2.0 and 0.3 < metrics["comp_cm"] < 2.0
    assert metrics["comp_ratio"] == 100.0


def test_unit_sphere_against_a_sphere_one_cm_larger():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    larger = trimesh.creation.icosphere(subdivisions=4, radius=1.01)
    # ICP can neither scale nor usefully move concentric spheres; it is off so only the distances are tested
    metrics = evaluate_reconstruction(larger, sphere, n_samples=20_000, mode="surface", icp=False)
    assert metrics["acc_cm"] == pytest.approx(1.0, abs=0.01)  # within 0.1 mm
    assert metrics["comp_cm"] == pytest.approx(1.0, abs=0.01)
    assert metrics["comp_ratio"] == 100.0


def test_icp_removes_a_small_rigid_offset():
    gt = room()
    moved = gt.copy()
    offset = np.eye(4)
    offset[:3, :3] = Rotation.from_euler("z", 1.0, degrees=True).as_matrix()
    offset[:3, 3] = (0.03, -0.02, 0.01)
    moved.apply_transform(offset)
    np.testing.assert_allclose(icp_align(moved, gt) @ offset, np.eye(4), atol=1e-6)
    aligned = evaluate_reconstruction(moved, gt, n_samples=20_000, mode="surface", icp=True)
    unaligned = evaluate_reconstruction(moved, gt, n_samples=20_000, mode="surface", icp=False)
    assert aligned["acc_cm"] < 1e-3
    assert unaligned["acc_cm"] > 1.0
    assert np.allclose(moved.vertices, gt.vertices @ offset[:3, :3].T + offset[:3, 3])  # input untouched


def test_precision_recall_and_fscore_of_a_half_reconstruction():
    left = trimesh.creation.box(extents=(1.0, 1.0, 0.01))
    right = left.copy()
    right.apply_translation((3.0, 0, 0))
    gt = trimesh.util.concatenate([left, right])
    metrics = evaluate_reconstruction(left, gt, n_samples=20_000, mode="surface", icp=False)
    assert metrics["precision"] == 100.0  # everything reconstructed is right
    assert metrics["recall"] == pytest.approx(50.0, abs=1.5)  # half the ground truth is missing
    assert metrics["comp_ratio"] == metrics["recall"]  # same 5 cm threshold
    p, r = metrics["precision"], metrics["recall"]
    assert metrics["fscore"] == pytest.approx(2 * p * r / (p + r))
    assert metrics["acc_cm"] < 1e-3
    # the missing half is 2 to 3 m away from the reconstruction: Comp is about half of 2.5 m
    assert metrics["comp_cm"] == pytest.approx(100 * 0.5 * 2.5, rel=0.05)


def test_samples_are_seeded():
    mesh = room()
    first = evaluate_reconstruction(mesh, mesh, n_samples=5_000, seed=1)
    assert evaluate_reconstruction(mesh, mesh, n_samples=5_000, seed=1) == first
    assert evaluate_reconstruction(mesh, mesh, n_samples=5_000, seed=2)["acc_cm"] != first["acc_cm"]


def test_bad_meshes_and_options_are_rejected():
    mesh = room()
    empty = trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int))
    flat = trimesh.Trimesh(np.zeros((3, 3)), np.array([[0, 1, 2]]), process=False)
    with pytest.raises(ValueError, match="reconstructed mesh has no faces"):
        evaluate_reconstruction(empty, mesh)
    with pytest.raises(ValueError, match="ground-truth mesh has zero surface area"):
        evaluate_reconstruction(mesh, flat)
    with pytest.raises(ValueError, match="unknown distance mode"):
        evaluate_reconstruction(mesh, mesh, mode="chamfer")
    with pytest.raises(ValueError, match="n_samples"):
        evaluate_reconstruction(mesh, mesh, n_samples=0)
