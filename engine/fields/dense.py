"""Multi-level dense feature grid with trilinear interpolation (spec 3.2), pure torch.

Level l has n_l = (nx, ny, nz) cells of at most the configured size in metres per axis, and a vertex at
every cell corner: vertex (i, j, k) sits at p_hat = (i/nx, j/ny, k/nz), so the interpolant is exact at
the vertices and trilinear inside a cell. Features are laid out level-major: [level0 f0..fC-1, level1 ...].
"""
from __future__ import annotations

import torch
from torch import nn

from engine.fields.encoding import Encoding, axis_cells


class DenseGrid(Encoding):
    """Trilinearly interpolated feature tables, one per level, indexed x + y*rx + z*rx*ry."""

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.feature_dim = feature_dim
        self.out_dim = feature_dim * len(cells_m)
        self.cells = [axis_cells(extent, c) for c in cells_m]
        # the same cell counts as a device tensor, so the forward pass needs no host-to-device copy
        self.register_buffer("cells_tensor", torch.tensor(self.cells, dtype=torch.int64), persistent=False)
        self.tables = nn.ParameterList(
            nn.Parameter(torch.empty(self.table_size(level), feature_dim).uniform_(-1e-4, 1e-4))
            for level in range(len(cells_m))
        )

    def vertices(self, level: int) -> tuple[int, int, int]:
        """Vertices per axis of a level (cells + 1)."""
        return tuple(n + 1 for n in self.cells[level])

    def table_size(self, level: int) -> int:
        rx, ry, rz = self.vertices(level)
        return rx * ry * rz

    def index(self, level: int, x: torch.Tensor, y: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Table rows of integer vertex coordinates (int64 tensors that broadcast together)."""
        rx, ry, _ = self.vertices(level)
        return x + y * rx + z * (rx * ry)

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"grid": list(self.tables)}

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        p_hat = p_hat.clamp(0.0, 1.0)
        features = []
        for level, table in enumerate(self.tables):
            cells = self.cells_tensor[level]
            q = p_hat * cells
            # Clamping the cell origin puts p_hat = 1 in the last cell (at weight 1), not past the grid.
            i0 = torch.minimum(q.floor().long(), cells - 1)
            frac = q - i0
            # Per axis the two corner coordinates and weights [N, 2]; the 8 corners are their outer
            # product laid out [N, z, y, x] -> [N, 8], which avoids materialising [N, 8, 3] tensors.
            ix, iy, iz = (torch.stack([i0[:, a], i0[:, a] + 1], -1) for a in range(3))
            wx, wy, wz = (torch.stack([1.0 - frac[:, a], frac[:, a]], -1) for a in range(3))
            rows = self.index(level, ix[:, None, None, :], iy[:, None, :, None], iz[:, :, None, None])
            w = wz[:, :, None, None] * wy[:, None, :, None] * wx[:, None, None, :]
            # index_select: several times faster than advanced indexing on the CPU
            corners = table.index_select(0, rows.reshape(-1)).view(-1, 8, self.feature_dim)
            features.append((corners * w.reshape(-1, 8, 1)).sum(1))
        return torch.cat(features, -1)
