"""Every spatial encoding interpolates exactly at its vertices and (tri/bi)linearly between them."""

import numpy as np
import pytest
import torch

from engine.fields.dense import DenseGrid
from engine.fields.encoding import axis_cells
from engine.fields.factorisation import Factorisation
from engine.fields.hash import HashGrid, spatial_hash
from engine.fields.hybrid import HybridGridTriPlane
from engine.fields.triplane import PLANE_AXES, TriPlane

EXTENT = torch.tensor([1.0, 0.5, 0.3], dtype=torch.float64)
CELLS_M = [0.24, 0.1]
# A linear function of p_hat per feature channel: value_c = A[c] . p_hat + B[c]
A = torch.tensor([[1.0, -2.0, 0.5], [0.3, 0.7, -1.1]])
B = torch.tensor([0.2, -0.4])


def linear_target(p_hat: torch.Tensor) -> torch.Tensor:
    return p_hat @ A.t() + B


def vertex_p_hat(cells: tuple[int, int, int]) -> torch.Tensor:
    """p_hat of every vertex of a level, in table order x + y*rx + z*rx*ry."""
    axes = [torch.arange(n + 1) / n for n in cells]
    z, y, x = torch.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    return torch.stack([x, y, z], -1).reshape(-1, 3)


def random_p_hat(n: int = 500) -> torch.Tensor:
    return torch.rand(n, 3, generator=torch.Generator().manual_seed(0))


def test_axis_cells_are_per_axis_in_metres():
    assert axis_cells(EXTENT, 0.24) == (5, 3, 2)  # ceil(1/.24), ceil(.5/.24), ceil(.3/.24)
    assert axis_cells(EXTENT, 0.1) == (10, 5, 3)  # exact multiples do not gain a cell
    assert axis_cells(torch.tensor([0.01, 1.0, 1.0]), 0.24)[0] == 1


def test_dense_grid_exact_at_vertices_and_linear_between():
    grid = DenseGrid(EXTENT, CELLS_M, feature_dim=2)
    assert grid.out_dim == 4 and [grid.table_size(level) for level in range(2)] == [6 * 4 * 3, 11 * 6 * 4]
    with torch.no_grad():
        for level, table in enumerate(grid.tables):
            table.copy_(linear_target(vertex_p_hat(grid.cells[level])))
    p = random_p_hat()
    out = grid(p)
    # Trilinear interpolation reproduces a linear function exactly, on every level.
    torch.testing.assert_close(out[:, 0:2], linear_target(p), atol=1e-5, rtol=0)
    torch.testing.assert_close(out[:, 2:4], linear_target(p), atol=1e-5, rtol=0)
    # Random table values are returned unchanged at the vertices (including the far faces p_hat = 1).
    with torch.no_grad():
        grid.tables[1].normal_()
    vertices = vertex_p_hat(grid.cells[1])
    torch.testing.assert_close(grid(vertices)[:, 2:4], grid.tables[1].detach(), atol=1e-5, rtol=0)


def test_dense_grid_clamps_points_outside_the_box():
    grid = DenseGrid(EXTENT, CELLS_M, feature_dim=2)
    outside = torch.tensor([[-0.5, 0.5, 0.5], [1.7, 0.5, 0.5]])
    torch.testing.assert_close(grid(outside), grid(outside.clamp(0, 1)))


def test_hash_indices_follow_instant_ngp_hash():
    ijk = torch.tensor([[1, 2, 3], [590, 433, 339], [0, 1, 0], [7, 0, 5]])
    # (x*1 ^ y*2654435761 ^ z*805459861) mod 2^32 mod 2^19, computed by hand with Python integers;
    # e.g. (0, 1, 0): 2654435761 = 0x9E3779B1, low 19 bits 0x779B1 = 489905.
    assert spatial_hash(ijk[:, 0], ijk[:, 1], ijk[:, 2], 2**19).tolist() == [128476, 339040, 489905, 243182]
    with pytest.raises(ValueError, match="power of two"):  # the low-bit mask is the modulo only for 2^k rows
        spatial_hash(ijk[:, 0], ijk[:, 1], ijk[:, 2], 1000)


def test_hash_grid_dense_levels_then_hashed_levels():
    extent = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
    grid = HashGrid(extent, [0.25, 0.05], feature_dim=2, log2_table_size=8)
    # level 0: 5^3 = 125 vertices fit 256 rows -> dense indexing; level 1: 21^3 = 9261 -> hashed into 256
    assert not grid.hashed(0) and grid.hashed(1)
    assert [t.shape[0] for t in grid.tables] == [125, 256]
    with torch.no_grad():
        grid.tables[0].copy_(linear_target(vertex_p_hat(grid.cells[0])))
        grid.tables[1].normal_()
    p = random_p_hat()
    torch.testing.assert_close(grid(p)[:, 0:2], linear_target(p), atol=1e-5, rtol=0)
    # The hashed level is the trilinear blend of the hashed rows of the 8 corners, by hand for one point.
    point = torch.tensor([[0.53, 0.11, 0.97]])
    q = point[0] * 20
    i0 = q.floor().long()
    frac = q - i0
    expected = torch.zeros(2)
    for corner in np.ndindex(2, 2, 2):
        offset = torch.tensor(corner)
        weight = torch.where(offset.bool(), frac, 1 - frac).prod()
        row = spatial_hash(*(i0 + offset), 256)
        expected += weight * grid.tables[1][row].detach()
    torch.testing.assert_close(grid(point)[0, 2:4], expected, atol=1e-6, rtol=0)
    # ... and exact at a vertex: the row its hash names.
    vertex = torch.tensor([[3 / 20, 17 / 20, 8 / 20]])
    row = spatial_hash(torch.tensor(3), torch.tensor(17), torch.tensor(8), 256)
    torch.testing.assert_close(grid(vertex)[0, 2:4], grid.tables[1][row].detach(), atol=1e-6, rtol=0)


def _set_planes_linear(triplane: TriPlane, a: torch.Tensor, b: torch.Tensor) -> None:
    """Plane (u, v) of each level holds a[:, u] * p_u + a[:, v] * p_v + b / 3 at its pixels, so the plane
    sum is the linear function a . p_hat + b (each axis appears in two planes, hence the 1/2)."""
    with torch.no_grad():
        for level, cells in enumerate(triplane.cells):
            for plane, (u, v) in zip(triplane.level_planes(level), PLANE_AXES):
                pu = (torch.arange(cells[u] + 1) / cells[u])[None, :]
                pv = (torch.arange(cells[v] + 1) / cells[v])[:, None]
                values = 0.5 * (a[:, u, None, None] * pu + a[:, v, None, None] * pv) + b[:, None, None] / 3
                plane.copy_(values[None])


def test_triplane_whole_plane_bilinear():
    triplane = TriPlane(EXTENT, CELLS_M, feature_dim=2)
    assert [tuple(p.shape) for p in triplane.level_planes(0)] == [(1, 2, 4, 6), (1, 2, 3, 6), (1, 2, 3, 4)]
    _set_planes_linear(triplane, A, B)
    p = random_p_hat()
    out = triplane(p)
    torch.testing.assert_close(out[:, 0:2], linear_target(p), atol=1e-5, rtol=0)
    torch.testing.assert_close(out[:, 2:4], linear_target(p), atol=1e-5, rtol=0)
    # Random pixels are read back at their own positions: the whole plane is addressed (not one
    # half of each axis, as [0, 1] coordinates passed unmapped to grid_sample would).
    with torch.no_grad():
        for plane in triplane.planes:
            plane.normal_()
    nx, ny, nz = triplane.cells[1]
    corner = torch.tensor([[0.0, 0.0, 0.0]])
    xy, xz, yz = (plane.detach()[0, :, 0, 0] for plane in triplane.level_planes(1))
    torch.testing.assert_close(triplane(corner)[0, 2:4], xy + xz + yz, atol=1e-6, rtol=0)
    vertex = torch.tensor([[4 / nx, 2 / ny, 1 / nz]])
    xy, xz, yz = triplane.level_planes(1)
    expected = xy[0, :, 2, 4] + xz[0, :, 1, 4] + yz[0, :, 1, 2]
    torch.testing.assert_close(triplane(vertex)[0, 2:4], expected.detach(), atol=1e-6, rtol=0)


def test_factorisation_is_plane_sum_times_line_sum():
    fact = Factorisation(EXTENT, CELLS_M, feature_dim=2)
    _set_planes_linear(fact.planes, A, B)
    line_a = torch.tensor([[0.4, 0.1, -0.6], [1.2, -0.3, 0.2]])
    line_b = torch.tensor([1.0, 0.5])
    with torch.no_grad():
        for level, cells in enumerate(fact.planes.cells):
            for axis in range(3):
                t = torch.arange(cells[axis] + 1) / cells[axis]
                line = line_a[:, axis, None] * t + line_b[:, None] / 3
                fact.lines[3 * level + axis].copy_(line[None, :, :, None])
    p = random_p_hat()
    expected = linear_target(p) * (p @ line_a.t() + line_b)
    out = fact(p)
    torch.testing.assert_close(out[:, 0:2], expected, atol=1e-5, rtol=0)
    torch.testing.assert_close(out[:, 2:4], expected, atol=1e-5, rtol=0)


@pytest.mark.parametrize("grid_class", [DenseGrid, HashGrid])
def test_hybrid_layout_grid_levels_then_coarse_plane(grid_class):
    grid = grid_class(EXTENT, CELLS_M, 2)
    plane = TriPlane(EXTENT, [0.24], 2)
    hybrid = HybridGridTriPlane(grid, plane)
    with torch.no_grad():
        for level, value in enumerate([(1.0, 2.0), (3.0, 4.0)]):
            grid.tables[level].copy_(torch.tensor(value).expand_as(grid.tables[level]))
        for plane_tensor, value in zip(plane.planes, [(5.0, 6.0), (0.5, 1.0), (-0.5, 1.0)]):
            plane_tensor.copy_(torch.tensor(value)[None, :, None, None].expand_as(plane_tensor))
    p = random_p_hat(7)
    parts = hybrid.encode(p)
    torch.testing.assert_close(parts["grid"], torch.tensor([1.0, 2.0, 3.0, 4.0]).expand(7, 4))
    torch.testing.assert_close(parts["plane"], torch.tensor([5.0, 8.0]).expand(7, 2))
    torch.testing.assert_close(hybrid(p), torch.tensor([1.0, 2.0, 3.0, 4.0, 5.0, 8.0]).expand(7, 6))
    assert hybrid.out_dim == 6 and hybrid.colour_dim == 4
    assert set(hybrid.parameter_kinds()) == {"grid", "plane"}
