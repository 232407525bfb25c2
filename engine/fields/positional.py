"""Positional encodings gamma(p_hat): identity (every F's default) and Gaussian Fourier features (MLP)."""
from __future__ import annotations

import torch
from torch import nn


class FourierFeatures(nn.Module):
    """sin(p_hat @ B) with B ~ N(0, 1) * scale, [3, n_features], fixed (spec 3: sin only, no cos).

    B is a buffer, not a parameter: the reference declares it learnable but never optimises it.
    """

    def __init__(self, n_features: int = 93, scale: float = 25.0):
        super().__init__()
        self.register_buffer("B", torch.randn(3, n_features) * scale)
        self.out_dim = n_features

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        return torch.sin(p_hat @ self.B)
