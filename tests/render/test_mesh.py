"""Marching-cubes extraction on analytic SDF fields."""

import numpy as np
import torch
from skimage.measure import marching_cubes

from engine.fields.field import Field
from engine.mesh.extract import cube_mask, extract_mesh

T = 0.1
BOUND = np.array([[-0.6, 0.6], [-0.5, 0.7], [-0.6, 0.55]])
CENTRE, RADIUS = np.array([0.05, 0.1, -0.05]), 0.35


class SphereField(Field):
    """The SDF of a sphere in truncation units; colour = a ramp of the position. `flip_beyond_m`
    optionally replaces the SDF far outside the sphere by a negative value (an artefact with |s| >= 3)."""

    def __init__(self, flip_beyond_m: float | None = None):
        super().__init__(BOUND)
        self.flip_beyond_m = flip_beyond_m

    def sdf(self, points):
        metric = (points - torch.tensor(CENTRE, dtype=points.dtype)).norm(dim=-1) - RADIUS
        if self.flip_beyond_m is not None:
            metric = torch.where(metric > self.flip_beyond_m, torch.full_like(metric, -0.5), metric)
        return metric / T

    def forward(self, points):
        return self.sdf(points), (points + 0.6).clamp(0, 1)

    def parameter_kinds(self):
        return {}


def test_sphere_mesh_within_half_a_voxel_with_vertex_colours():
    voxel = 0.04
    mesh = extract_mesh(SphereField(), BOUND, voxel_m=voxel, chunk=5000)
    assert len(mesh.faces) > 1000 and mesh.faces.max() < len(mesh.vertices)
    radial = np.linalg.norm(mesh.vertices - CENTRE, axis=1) - RADIUS
    assert np.abs(radial).max() < voxel / 2
    np.testing.assert_allclose(mesh.colors, np.clip(mesh.vertices + 0.6, 0, 1), atol=1e-6)
    # faces are oriented outwards (degenerate zero-area faces aside)
    tri = mesh.vertices[mesh.faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (np.einsum("ij,ij->i", normals, tri.mean(1) - CENTRE) >= -1e-12).all()


def test_cubes_with_a_truncated_corner_are_skipped():
    # Beyond 0.32 m from the sphere the SDF flips sign (|s| = 5 > 3 on one side): a spurious surface
    # that the reference implementation's truncation test removes. The real sphere must stay complete.
    clean = extract_mesh(SphereField(), BOUND, voxel_m=0.04)
    flipped = extract_mesh(SphereField(flip_beyond_m=0.32), BOUND, voxel_m=0.04)
    radial = np.linalg.norm(flipped.vertices - CENTRE, axis=1) - RADIUS
    assert np.abs(radial).max() < 0.02
    assert len(flipped.faces) == len(clean.faces)
    unmasked = marching_cubes(
        SphereField(flip_beyond_m=0.32).sdf(torch.tensor(grid_points(0.04))).numpy().reshape(31, 31, 30), 0.0
    )[1]
    assert len(unmasked) > len(clean.faces)  # without the mask the artefact would be meshed


def grid_points(voxel: float) -> np.ndarray:
    axes = [np.linspace(lo, hi, int(round((hi - lo) / voxel)) + 1) for lo, hi in BOUND]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def test_cube_mask_is_read_at_the_far_corner():
    volume = np.full((3, 3, 3), 1.0)
    volume[0, 0, 0] = -1.0  # only cube (0, 0, 0) straddles the level
    mask, has_surface = cube_mask(volume, 3.0)
    assert has_surface and mask[1, 1, 1] and mask.sum() == 8  # all 8 cubes pass the |s| < 3 test
    assert len(marching_cubes(volume, 0.0, mask=mask)[1]) == 1
    volume[2, 2, 2] = 4.0  # cube (1, 1, 1) now has a truncated corner
    assert not cube_mask(volume, 3.0)[0][2, 2, 2]


def test_no_surface_gives_an_empty_mesh():
    class Far(SphereField):
        def sdf(self, points):
            return torch.full((len(points),), 2.0)

    mesh = extract_mesh(Far(), BOUND, voxel_m=0.1)
    assert mesh.vertices.shape == (0, 3) and mesh.faces.shape == (0, 3)
    # everything beyond the truncation (e.g. a field that never learnt anything) is empty too
    mesh = extract_mesh(SphereField(), BOUND, voxel_m=0.1, truncation_units=0.1)
    assert len(mesh.faces) == 0
