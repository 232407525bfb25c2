"""Per-voxel meshing of an analytic sphere; keyframe insertion and selection by voxel coverage."""

import math

import numpy as np
import torch
import trimesh

from engine.fields.explicit import ExplicitField, ExplicitFieldConfig, morton_decode
from engine.mesh.voxels import extract_voxel_mesh
from engine.slam.keyframes import CoverageKeyframes, MappedFrame

T = 0.05
CENTRE = torch.tensor([0.05, 0.02, -0.01], dtype=torch.float64)
RADIUS = 0.33


def sphere_field() -> ExplicitField:
    """A field whose SDF is the trilinear interpolation of the sphere's SDF at the voxel vertices."""
    field = ExplicitField(
        ExplicitFieldConfig(max_vertices=20_000, fine_cell_m=0.1), torch.tensor([[-1.0, 1], [-1, 1], [-1, 1]])
    )
    axis = torch.arange(-6, 6)
    coords = torch.cartesian_prod(axis, axis, axis)
    corners = coords[:, None, :].double() + torch.tensor([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    distance = (corners * 0.1 - CENTRE).norm(dim=-1) - RADIUS
    field.voxels.insert(coords[(distance.amin(1) < 0) & (distance.amax(1) > 0)])  # voxels the surface crosses
    vertices = morton_decode(field.voxels.vertex_index.sorted_keys).double() * 0.1
    with torch.no_grad():
        field.prior[field.voxels.vertex_index.sorted_ids] = (((vertices - CENTRE).norm(dim=1) - RADIUS) / T).float()
        field.sdf_mlp[-1].weight.zero_()  # no residual: the SDF is the prior alone
        field.rgb_mlp[-1].weight.zero_()  # colour sigmoid(0) = 0.5
    return field


def test_per_voxel_marching_cubes_reconstructs_a_sphere():
    field = sphere_field()
    mesh = extract_voxel_mesh(field, samples=8)
    radius_error = np.abs(np.linalg.norm(mesh.vertices - CENTRE.numpy(), axis=1) - RADIUS)
    # the trilinear interpolant of the convex |p - c| - r over 10 cm cells lies above it by up to
    # ~h^2/8 * 2/r ~ 8 mm, so the surface shrinks a little
    assert radius_error.max() < 1e-2 and radius_error.mean() < 6e-3
    # the vertices lie on the zero level of the field itself (marching cubes on 1.4 cm lattice cells)
    points = torch.as_tensor(mesh.vertices, dtype=torch.float32)
    owner = field.voxels.lookup(torch.floor(points / 0.1).long())
    inside = owner >= 0  # vertices exactly on a face may round into an unallocated neighbour
    sdf, _ = field(points[inside], owner[inside])
    assert inside.float().mean() > 0.9 and (sdf.abs() * T).max() < 1e-3
    surface = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    assert surface.is_watertight  # the pieces of neighbouring voxels share their face vertices
    assert abs(surface.area - 4 * math.pi * RADIUS**2) / (4 * math.pi * RADIUS**2) < 0.05
    assert np.allclose(mesh.colors, 0.5)


def test_voxels_without_a_sign_change_give_no_triangles():
    field = sphere_field()
    with torch.no_grad():
        field.prior.fill_(1.0)  # free space everywhere
    mesh = extract_voxel_mesh(field)
    assert mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)


def frame(index: int, voxels: list[int]) -> MappedFrame:
    empty = torch.zeros(0)
    return MappedFrame(index, empty, empty, torch.eye(4), empty.long(), torch.tensor(sorted(voxels)))


def test_keyframe_insertion_by_voxel_overlap_and_age():
    keyframes = CoverageKeyframes(window=5, insert_ratio=0.55, max_gap=10)
    keyframes.add(frame(0, [0, 1, 2, 3]))
    assert keyframes.overlap_with_last(torch.tensor([2, 3, 4, 5])) == 2 / 6
    assert keyframes.should_insert(frame(1, [2, 3, 4, 5]))  # IoU 1/3 < 0.55
    assert not keyframes.should_insert(frame(2, [0, 1, 2, 3, 4]))  # IoU 4/5
    assert keyframes.should_insert(frame(11, [0, 1, 2, 3]))  # more than 10 frames since the last keyframe


def test_keyframe_selection_is_greedy_max_coverage_with_reset():
    keyframes = CoverageKeyframes(window=2, insert_ratio=0.55, max_gap=100)
    for index, voxels in enumerate([[0, 1, 2, 3], [2, 3, 4], [5], [0, 1]]):
        keyframes.add(frame(index, voxels))
    # all voxels uncovered: A covers 4, then B and C each add 1 new voxel, B comes first
    assert [f.index for f in keyframes.select()] == [0, 1]
    # only voxel 5 is left: C; then nothing is left, so all but C's voxels are uncovered again: A
    assert [f.index for f in keyframes.select()] == [2, 0]
    # uncovered now {4}: B, then the reset leaves out B's voxels {2,3,4}: D and A tie on {0,1}, A first
    assert [f.index for f in keyframes.select()] == [1, 0]
    small = CoverageKeyframes(window=10, insert_ratio=0.55, max_gap=100)
    small.add(frame(0, [1]))
    small.add(frame(3, [2]))
    assert [f.index for f in small.select()] == [0, 3]  # within the window: all of them
