"""Factorisation encoding, the paper's "Fact." (Table 1, Phi_fac): per level (sum of planes) * (sum of lines).

The planes are a tri-plane (whole-plane sampling); each level adds three lines [1, C, R, 1] along x, y, z
sampled linearly at p_hat mapped to [-1, 1]. This elementwise product of the plane sum and the line sum
is what the reference implementation computes (not TensoRF's sum of matched plane-line products).
"""

from __future__ import annotations

import torch
from torch import nn

from engine.fields.encoding import Encoding
from engine.fields.triplane import TriPlane, _normal_parameter, plane_coordinates, sample_plane_cn


class Factorisation(Encoding):
    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int):
        super().__init__()
        self.out_dim = feature_dim * len(cells_m)
        self.planes = TriPlane(extent, cells_m, feature_dim)
        self.lines = nn.ParameterList(
            _normal_parameter(1, feature_dim, cells[axis] + 1, 1) for cells in self.planes.cells for axis in range(3)
        )

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"plane": list(self.planes.planes) + list(self.lines)}

    def line_sum(self, p_hat: torch.Tensor) -> torch.Tensor:
        """Per-level sums of the three line features, levels concatenated [N, C*L]."""
        return self._line_sum_cn(p_hat).t()

    def _line_sum_cn(self, p_hat: torch.Tensor) -> torch.Tensor:
        """line_sum in the channel-major layout [C*L, N]."""
        g = p_hat.clamp(0.0, 1.0) * 2.0 - 1.0
        # a line [1, C, R, 1] is sampled as a plane of width 1 at (0, t): uv[axis] [N, 2] (strided views).
        # One unbind shared by the levels rather than an index per line: each index's backward would
        # allocate and add a zero [N, 3, 2] tensor, the unbind's backward stacks the three gradients once.
        uv = torch.stack([torch.zeros_like(g), g], -1).unbind(1)
        lines = list(self.lines)
        sums = [
            sample_plane_cn(lines[3 * level], uv[0])
            + sample_plane_cn(lines[3 * level + 1], uv[1])
            + sample_plane_cn(lines[3 * level + 2], uv[2])
            for level in range(len(self.planes.cells))
        ]
        return sums[0] if len(sums) == 1 else torch.cat(sums, 0)

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        return (self.planes.features_cn(plane_coordinates(p_hat)) * self._line_sum_cn(p_hat)).t()
