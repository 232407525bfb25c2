"""Hybrid encodings Dense+Tri and Hash+Tri (paper section 4.2, Hybrid Encoding).

A grid of L levels (dense or hash) plus a single-level tri-plane at the plane cell size: the coarse level is
described by grid and plane features together, the fine levels by the grid only.
Output layout [N, L*C + C]: channels [0, L*C) are the grid features (level-major), the last C channels the
tri-plane features. Only the grid channels feed the colour decoder (as the reference implementation's
hybrid decoder), hence `colour_channels`.
"""

from __future__ import annotations

import torch
from torch import nn

from engine.fields.dense import DenseGrid
from engine.fields.encoding import Encoding
from engine.fields.triplane import TriPlane


class HybridGridTriPlane(Encoding):
    def __init__(self, grid: DenseGrid, plane: TriPlane):
        super().__init__()
        self.grid = grid
        self.plane = plane
        self.out_dim = grid.out_dim + plane.out_dim
        self.colour_channels = slice(0, grid.out_dim)

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {**self.grid.parameter_kinds(), **self.plane.parameter_kinds()}

    def encode(self, p_hat: torch.Tensor) -> dict[str, torch.Tensor]:
        """The two parts separately: {"grid": [N, L*C], "plane": [N, C]}."""
        return {"grid": self.grid(p_hat), "plane": self.plane(p_hat)}

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        parts = self.encode(p_hat)
        return torch.cat([parts["grid"], parts["plane"]], -1)
