"""Factorisation encoding, the paper's "Fact." (spec 3.5): per level (sum of planes) * (sum of lines).

The planes are a tri-plane (whole-plane sampling); each level adds three lines [1, C, R, 1] along x, y, z
sampled linearly at p_hat mapped to [-1, 1]. This elementwise product of the plane sum and the line sum
is what the benchmark implements (not TensoRF's sum of matched plane-line products).
"""
from __future__ import annotations

import torch
from torch import nn

from engine.fields.encoding import Encoding
from engine.fields.triplane import TriPlane, _normal_parameter, sample_line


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
        g = p_hat.clamp(0.0, 1.0) * 2.0 - 1.0
        lines = list(self.lines)
        sums = [
            sum(sample_line(lines[3 * level + axis], g[:, axis]) for axis in range(3))
            for level in range(len(self.planes.cells))
        ]
        return torch.cat(sums, -1)

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        return self.planes(p_hat) * self.line_sum(p_hat)
