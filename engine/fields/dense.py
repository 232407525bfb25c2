"""Multi-level dense feature grid with trilinear interpolation (spec 3.2), pure torch.

Level l has n_l = (nx, ny, nz) cells of at most the configured size in metres per axis, and a vertex at
every cell corner: vertex (i, j, k) sits at p_hat = (i/nx, j/ny, k/nz), so the interpolant is exact at
the vertices and trilinear inside a cell. Features are laid out level-major: [level0 f0..fC-1, level1 ...].
"""
from __future__ import annotations

import torch
from torch import nn

from engine.fields.encoding import Encoding, axis_cells

# The 8 corners of a cell as (dx, dy, dz) offsets, [8, 3].
_CORNERS = torch.tensor([[(c >> 0) & 1, (c >> 1) & 1, (c >> 2) & 1] for c in range(8)])


class DenseGrid(Encoding):
    """Trilinearly interpolated feature tables, one per level, indexed x + y*rx + z*rx*ry."""

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.feature_dim = feature_dim
        self.out_dim = feature_dim * len(cells_m)
        self.cells = [axis_cells(extent, c) for c in cells_m]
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

    def index(self, level: int, ijk: torch.Tensor) -> torch.Tensor:
        """Table rows of integer vertex coordinates ijk [..., 3] (int64)."""
        rx, ry, _ = self.vertices(level)
        return ijk[..., 0] + ijk[..., 1] * rx + ijk[..., 2] * (rx * ry)

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"grid": list(self.tables)}

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        p_hat = p_hat.clamp(0.0, 1.0)
        corners = _CORNERS.to(p_hat.device)
        features = []
        for level, table in enumerate(self.tables):
            cells = torch.tensor(self.cells[level], device=p_hat.device)
            q = p_hat * cells
            # Clamping the cell origin puts p_hat = 1 in the last cell (at weight 1), not past the grid.
            i0 = torch.minimum(q.floor().long(), cells - 1)
            frac = q - i0
            ijk = i0[:, None, :] + corners  # [N, 8, 3]
            # Corner weight: product over axes of frac (offset 1) or 1 - frac (offset 0).
            w = torch.where(corners.bool(), frac[:, None, :], 1.0 - frac[:, None, :]).prod(-1)  # [N, 8]
            rows = table[self.index(level, ijk).reshape(-1)].view(-1, 8, self.feature_dim)
            features.append((rows * w[..., None]).sum(1))
        return torch.cat(features, -1)
