"""Positional encodings gamma(p_hat): identity (every F's default) and Gaussian Fourier features (MLP)."""

from __future__ import annotations

import torch
from torch import nn


class FourierFeatures(nn.Module):
    """sin(p_hat @ B) with B ~ N(0, 1) * scale, [3, n_features], fixed (sin only, no cos, as the reference
    implementation); with `cos`, [sin(p_hat @ B), cos(p_hat @ B)] (2 * n_features channels).

    Sin alone is not shift invariant: its kernel sum_b sin(b.x) sin(b.y) has a term in cos(b.(x + y)),
    and near p_hat = 0 (the box's minimum corner) every feature is close to 0 and linear in p_hat, so the
    MLP's resolution falls towards that corner. With cos the kernel is sum_b cos(b.(x - y)), the same
    everywhere in the box.
    B is a buffer, not a parameter: the reference implementation declares it learnable but never
    optimises it.
    """

    B: torch.Tensor  # buffer [3, n_features]

    def __init__(self, n_features: int = 93, scale: float = 25.0, cos: bool = False):
        super().__init__()
        self.register_buffer("B", torch.randn(3, n_features) * scale)
        self.cos = cos
        self.out_dim = 2 * n_features if cos else n_features

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        phase = p_hat @ self.B
        if self.cos:
            return torch.cat([torch.sin(phase), torch.cos(phase)], -1)
        return torch.sin(phase)
