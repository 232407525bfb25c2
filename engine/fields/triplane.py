"""Tri-plane encoding (paper Table 1, Phi_tri) sampled over the whole plane.

The reference implementation passes p_hat in [0, 1] to grid_sample, whose coordinates span [-1, 1], so
it reads only one half of each plane axis; here p_hat is mapped onto [-1, 1] first.

Per level three feature planes xy [1, C, Ry, Rx], xz [1, C, Rz, Rx], yz [1, C, Rz, Ry] with R = cells + 1
pixels per axis; p_hat in [0, 1] is mapped to [-1, 1] and sampled bilinearly with align_corners=True,
so pixel k of an axis with n cells sits at p_hat = k / n (the same vertices as the dense grid).
Per-level feature = f_xy + f_xz + f_yz; levels concatenated.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from engine.fields.encoding import Encoding, axis_cells

# (first, second) p_hat axes of each plane; the first indexes the plane's last (width) tensor axis.
PLANE_AXES = ((0, 1), (0, 2), (1, 2))


def sample_plane_cn(plane: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinear features [C, N] (grid_sample's own layout, no copy) of plane [1, C, H, W] at uv [N, 2], which
    may be a strided view (plane_coordinates).

    The [1, C, 1, N] output is reshaped, not indexed: the backward of an index (select) allocates a zero
    tensor of the input's shape and copies the gradient into it, a reshape's backward is a view.
    """
    grid = uv[None, None]
    out = F.grid_sample(plane, grid, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(plane.shape[1], len(uv))


def plane_coordinates(p_hat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """uv [N, 2] in [-1, 1] of every point on the xy, xz and yz planes: strided views of one [N, 3] tensor.

    Views, not a gather: grid_sample reads strided coordinates, and the backward of a gather (index_put with
    accumulation) cost a tri-plane tracking step more than all its plane samples' backward (docs/benchmarks.md).
    """
    g = p_hat.clamp(0.0, 1.0) * 2.0 - 1.0
    return g[:, 0:2], g[:, 0::2], g[:, 1:3]


def _normal_parameter(*shape: int) -> nn.Parameter:
    return nn.Parameter(torch.randn(*shape) * 0.01)


class TriPlane(Encoding):
    """Sum of three bilinear feature planes per level."""

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.out_dim = feature_dim * len(cells_m)
        self.cells = [axis_cells(extent, c) for c in cells_m]
        self.planes = nn.ParameterList()
        for cells in self.cells:
            for a, b in PLANE_AXES:
                self.planes.append(_normal_parameter(1, feature_dim, cells[b] + 1, cells[a] + 1))

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"plane": list(self.planes)}

    def level_planes(self, level: int) -> list[nn.Parameter]:
        return list(self.planes)[3 * level : 3 * level + 3]

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        return self.features_cn(plane_coordinates(p_hat)).t()

    def features_cn(self, uv: tuple[torch.Tensor, ...]) -> torch.Tensor:
        """Features [L*C, N] (levels stacked) at the plane coordinates (xy, xz, yz) of plane_coordinates;
        summed and stacked in grid_sample's channel-major layout, transposed once by the caller."""
        planes = list(self.planes)
        levels = []
        for level in range(len(self.cells)):
            xy, xz, yz = planes[3 * level : 3 * level + 3]
            levels.append(sample_plane_cn(xy, uv[0]) + sample_plane_cn(xz, uv[1]) + sample_plane_cn(yz, uv[2]))
        return levels[0] if len(levels) == 1 else torch.cat(levels, 0)
