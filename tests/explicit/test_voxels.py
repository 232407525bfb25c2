"""Sparse voxels, their hash maps and the projective SDF prior on analytic planes."""

import math

import numpy as np
import pytest
import torch

from engine.data.sequence import Intrinsics
from engine.fields.explicit import (
    ExplicitField,
    ExplicitFieldConfig,
    KeyIndex,
    SparseVoxels,
    morton_decode,
    morton_encode,
)

T = 0.05
K = Intrinsics(width=64, height=48, fx=40.0, fy=40.0, cx=31.5, cy=23.5)


def test_morton_codes_interleave_bits_and_round_trip():
    offset = 1 << 20  # coordinates are shifted to be non-negative before interleaving
    code = morton_encode(torch.tensor([[1 - offset, 0 - offset, 0 - offset]]))
    assert int(code) == 0b001  # x is the lowest bit of each triple
    code = morton_encode(torch.tensor([[0 - offset, 1 - offset, 1 - offset]]))
    assert int(code) == 0b110
    coords = torch.randint(-(1 << 20), 1 << 20, (500, 3), generator=torch.Generator().manual_seed(0))
    assert torch.equal(morton_decode(morton_encode(coords)), coords)
    with pytest.raises(ValueError, match="voxel_m"):
        morton_encode(torch.tensor([[1 << 20, 0, 0]]))


def test_key_index_hands_out_consecutive_ids_and_finds_them():
    index = KeyIndex()
    ids, new = index.insert(torch.tensor([40, 7, 40, 12]))
    assert new.tolist() == [7, 12, 40] and ids.tolist() == [2, 0, 2, 1]
    ids, new = index.insert(torch.tensor([12, 3]))
    assert new.tolist() == [3] and ids.tolist() == [1, 3]
    assert index.find(torch.tensor([3, 7, 12, 40, 5])).tolist() == [3, 0, 1, 2, -1]


def test_voxels_share_the_vertices_of_common_corners():
    voxels = SparseVoxels(0.1, max_vertices=20)
    ids = voxels.insert(torch.tensor([[0, 0, 0], [1, 0, 0], [0, 0, 0]]))
    assert ids.tolist() == [0, 1, 0] and len(voxels) == 2 and voxels.num_vertices == 12
    left, right = voxels.corner_vertices.tolist()
    # corner 4x + 2y + z: the +x face of voxel (0,0,0) is the -x face of voxel (1,0,0)
    assert left[4:] == right[:4]
    assert voxels.lookup(torch.tensor([[1, 0, 0], [2, 0, 0], [-1, 0, 0]])).tolist() == [1, -1, -1]
    with pytest.raises(ValueError, match="max_vertices"):
        voxels.insert(torch.tensor([[5, 5, 5], [7, 7, 7]]))
    assert len(voxels) == 2  # a refused insertion leaves the map as it was


def fronto_parallel_plane(c2w: np.ndarray, distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Depth map of a plane perpendicular to the optical axis, and its back-projected world points."""
    depth = torch.full((K.height, K.width), distance)
    directions = torch.as_tensor(K.camera_directions()).reshape(-1, 3)
    c2w_t = torch.as_tensor(c2w, dtype=torch.float32)
    points = (directions * distance) @ c2w_t[:3, :3].T + c2w_t[:3, 3]
    return depth, points


def test_allocation_keeps_populated_voxels_and_inflates_towards_near_faces():
    # camera at the origin looking down -z; plane z = -1.205: the points' mean sits at 95 % of voxel
    # layer z = -13, so every kept voxel also allocates its +z neighbour (layer -12)
    depth, points = fronto_parallel_plane(np.eye(4), 1.205)
    voxels = SparseVoxels(0.1, max_vertices=100_000)
    seen = voxels.allocate_from_points(points, min_points=10, inflate_margin=0.1)

    coords = np.floor(points.numpy() / 0.1).astype(np.int64)
    unique, counts = np.unique(coords, axis=0, return_counts=True)
    kept = {tuple(c) for c in unique[counts > 10]}
    allocated = {tuple(c) for c in voxels.coords.tolist()}
    assert kept and all(c[2] == -13 for c in kept)
    assert {c for c in allocated if c[2] == -12} == {(x, y, -12) for x, y, _ in kept}
    assert kept <= allocated
    assert {c[2] for c in allocated} == {-13, -12}
    assert seen.tolist() == sorted(range(len(voxels)))  # every voxel was touched by this frame


def test_projective_prior_matches_the_true_sdf_at_the_vertices_near_a_plane():
    # a tilted, shifted camera facing a plane 1.23 m away along its optical axis
    angle = math.radians(30.0)
    c2w = np.eye(4)
    c2w[:3, :3] = [[math.cos(angle), 0, math.sin(angle)], [0, 1, 0], [-math.sin(angle), 0, math.cos(angle)]]
    c2w[:3, 3] = [0.37, -0.21, 0.55]
    depth, points = fronto_parallel_plane(c2w, 1.23)
    field = ExplicitField(ExplicitFieldConfig(max_vertices=100_000), torch.tensor([[-3.0, 3], [-3, 3], [-3, 3]]))
    field.voxels.allocate_from_points(points, min_points=10, inflate_margin=0.1)
    accepted = field.initialise_prior(depth, torch.as_tensor(c2w, dtype=torch.float32), K, T)
    assert 0 < accepted <= len(field.voxels)

    vertex_coords = morton_decode(field.voxels.vertex_index.sorted_keys).double() * 0.1
    vertex_ids = field.voxels.vertex_index.sorted_ids
    normal = -torch.as_tensor(c2w[:3, 2])  # the optical axis; the camera side is positive
    plane_point = torch.as_tensor(c2w[:3, 3]) + 1.23 * normal
    true_sdf = -(vertex_coords - plane_point) @ normal
    has_prior = field.vertex_has_prior[vertex_ids]
    near = true_sdf.abs() < 0.25
    assert has_prior[near].float().mean() > 0.5
    error = (field.prior.detach()[vertex_ids].double() * T - true_sdf)[has_prior & near]
    assert error.abs().max() < 1e-3
    # a second frame cannot overwrite an accepted prior (first writer wins); nothing is pending any more
    before = field.prior.detach().clone()
    assert (
        field.initialise_prior(depth + 0.3, torch.as_tensor(c2w, dtype=torch.float32), K, T)
        <= len(field.voxels) - accepted
    )
    assert torch.equal(
        field.prior.detach()[field.vertex_has_prior & (before != 0)], before[field.vertex_has_prior & (before != 0)]
    )


def test_voxels_partly_outside_the_image_are_not_initialised():
    depth, points = fronto_parallel_plane(np.eye(4), 1.0)
    field = ExplicitField(ExplicitFieldConfig(max_vertices=10_000), torch.tensor([[-3.0, 3], [-3, 3], [-3, 3]]))
    # one voxel well inside the view, one straddling the image's left border (x = -0.79 at 1 m)
    inside, straddling = field.voxels.insert(torch.tensor([[0, 0, -10], [-8, 0, -10]])).tolist()
    assert field.initialise_prior(depth, torch.eye(4), K, T) == 1
    assert field.voxel_has_prior[[inside, straddling]].tolist() == [True, False]
    inner = field.voxels.corner_vertices[inside]
    corner_z = field.voxels.min_corners(torch.tensor([inside]))[0, 2] + torch.tensor([0.0, 0.1]).repeat(4)
    assert torch.allclose(field.prior.detach()[inner] * T, corner_z + 1.0, atol=1e-6)
