"""The encoding seam: points normalised into the scene box -> features.

An encoding owns its parameters and says which learning-rate kind each belongs to, so the mapper can
give grids, planes and decoders their own rates. Its input is p_hat in [0, 1]^3 (points outside the box
are clamped onto its faces by the spatial encodings: a clean choice, where the reference implementation's
tcnn grid wraps).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import math

import torch
from torch import nn


class Encoding(nn.Module, ABC):
    """Maps p_hat [N, 3] to features [N, out_dim]."""

    out_dim: int
    # Channels of the output that feed the colour decoder in the coupled(base) structure.
    # All of them, except in the hybrids, whose tri-plane features are geometry-only (as the reference
    # implementation's hybrid decoder).
    colour_channels: slice = slice(None)
    # Set by the mapper for `mapping.optimizer: sparse_adam` on the encodings of the kinds the field's plugin
    # declares sparse (engine.plugins.FieldPlugin.sparse_kinds); such an encoding then gives its tables
    # row-sparse gradients. The others ignore it.
    sparse_grad: bool = False

    @abstractmethod
    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        """Parameters grouped by learning-rate kind ("grid" or "plane")."""

    @property
    def colour_dim(self) -> int:
        return len(range(self.out_dim)[self.colour_channels])


def axis_cells(extent: torch.Tensor, cell_m: float) -> tuple[int, int, int]:
    """Cells per axis so that no cell exceeds cell_m metres (docs/protocol.md, "grid cells")."""
    # The small tolerance keeps an axis that is an exact multiple of the cell from gaining one cell.
    nx, ny, nz = (max(1, math.ceil(float(length) / cell_m - 1e-6)) for length in extent)
    return nx, ny, nz
