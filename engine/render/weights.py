"""Geometric rendering functions G (paper Table 1; docs/protocol.md, "SDF(density) beta", "SDF(surface)"):
normalised SDF s -> ray weights.

Every renderer maps sdf [R, S] (in truncation units) and sorted depths z [R, S] to weights [R, S];
colour and depth are sum(w c) and sum(w z). SDF(surface) also needs the ray directions and the SDF
gradient at the samples (`needs_gradient`). Renderers are modules so they can own a learnable beta or
sharpness (the mapper optimises those at the decoder learning rate).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch
from torch import nn

from engine.render.config import NEUS_START_LOG_SHARPNESS


def _transmittance_weights(alpha: torch.Tensor, eps: float) -> torch.Tensor:
    """w_i = alpha_i * prod_{j<i} (1 - alpha_j + eps)."""
    survive = torch.cumprod(1.0 - alpha + eps, -1)
    return alpha * torch.cat([torch.ones_like(alpha[:, :1]), survive[:, :-1]], -1)


class Renderer(nn.Module, ABC):
    """G: weights(sdf, z, ...) -> [R, S]."""

    needs_gradient: bool = False

    @abstractmethod
    def weights(
        self,
        sdf: torch.Tensor,
        z: torch.Tensor,
        *,
        truncation: float,
        dirs: torch.Tensor | None = None,
        grad: torch.Tensor | None = None,
        progress: float = 0.0,
    ) -> torch.Tensor:
        """Ray weights [R, S] of samples with SDF sdf [R, S] (truncation units) at sorted z-depths z [R, S]."""


class SdfDirect(Renderer):
    """Co-SLAM style (paper Table 1, SDF(direct)): w = sig(s/T) sig(-s/T) on the normalised s, kept up to T
    behind the first surface crossing, normalised to sum 1 (mask and normalisation as the reference
    implementation)."""

    def weights(self, sdf, z, *, truncation, dirs=None, grad=None, progress=0.0):
        w = torch.sigmoid(sdf / truncation) * torch.sigmoid(-sdf / truncation)
        # A sign change between neighbours; unlike the reference implementation's s_k * s_k+1 < 0 this also
        # catches a sample lying exactly on the surface (s = 0), which would otherwise mask the whole ray.
        crossing = (torch.sign(sdf[:, :-1]) != torch.sign(sdf[:, 1:])).to(sdf.dtype)
        first = crossing.argmax(-1, keepdim=True)  # 0 where the ray never crosses
        z_min = z.gather(-1, first)
        w = w * (z < z_min + truncation).to(w.dtype)
        return w / (w.sum(-1, keepdim=True) + 1e-8)


class SdfDensity(Renderer):
    """ESLAM style (paper Table 1, SDF(density)): alpha = 1 - exp(-beta sig(-beta s)), no interval length,
    w = alpha T_i."""

    def __init__(self, beta: float = 10.0, learnable: bool = False):
        super().__init__()
        if learnable:
            self.beta = nn.Parameter(torch.tensor(float(beta)))
        else:
            self.register_buffer("beta", torch.tensor(float(beta)))

    def weights(self, sdf, z, *, truncation, dirs=None, grad=None, progress=0.0):
        alpha = 1.0 - torch.exp(-self.beta * torch.sigmoid(-self.beta * sdf))
        return _transmittance_weights(alpha, 1e-10)


class SdfSurface(Renderer):
    """NeuS's unbiased weights (the paper's SDF(surface); docs/protocol.md, "SDF(surface)").

    cos is NeuS's unnormalised directional derivative of the SDF: in our units T * <unit ray direction,
    grad s> (s in truncation units, so |grad s| = 1/T on a true SDF and cos is the cosine there), clamped to
    [-1, 1]. The gradient is never normalised: a truncated SDF is flat in free space, where a normalised
    gradient would still have length 1 and give empty space opacity. cos is annealed from NeuS's
    half-cosine to the true one over the first `anneal_fraction` of the sequence; the half-cosine is -1/2
    where the truncated SDF is flat, and the starting k keeps that drop transparent (docs/protocol.md). The SDF
    change over a sample's interval is cos * (metric interval length) / T; alpha is the logistic CDF drop
    across it with learnable sharpness k = exp(log_sharpness), 10 at the start: the CDF must saturate inside the
    truncation band (s = +-1), or flat free space and the far side of a surface keep some opacity. The last
    interval repeats the one before it.
    """

    needs_gradient = True

    def __init__(
        self, init_log_sharpness: float = NEUS_START_LOG_SHARPNESS, learnable: bool = True, anneal_fraction: float = 0.1
    ):
        super().__init__()
        value = torch.tensor(float(init_log_sharpness))
        if learnable:
            self.log_sharpness = nn.Parameter(value)
        else:
            self.register_buffer("log_sharpness", value)
        self.anneal_fraction = anneal_fraction

    def anneal_ratio(self, progress: float) -> float:
        if self.anneal_fraction == 0.0:
            return 1.0
        return min(max(progress, 0.0) / self.anneal_fraction, 1.0)

    def weights(self, sdf, z, *, truncation, dirs=None, grad=None, progress=0.0):
        if dirs is None or grad is None:
            raise ValueError("SDF(surface) needs the ray directions and the SDF gradient at the samples")
        dir_norm = dirs.norm(dim=-1, keepdim=True)
        cos = (truncation * ((dirs / dir_norm)[:, None, :] * grad).sum(-1)).clamp(-1.0, 1.0)
        r = self.anneal_ratio(progress)
        iter_cos = -(torch.relu(0.5 - 0.5 * cos) * (1.0 - r) + torch.relu(-cos) * r)
        dz = z[:, 1:] - z[:, :-1]
        dz = torch.cat([dz, dz[:, -1:]], -1)
        half_step = iter_cos * dz * dir_norm / (2.0 * truncation)
        k = torch.exp(self.log_sharpness)
        prev_cdf = torch.sigmoid(k * (sdf - half_step))
        next_cdf = torch.sigmoid(k * (sdf + half_step))
        # No epsilon in the numerator (NeuS has one): with ~60 samples in front of the surface it would
        # leak transmittance onto empty space.
        alpha = ((prev_cdf - next_cdf) / (prev_cdf + 1e-5)).clamp(0.0, 1.0)
        return _transmittance_weights(alpha, 1e-7)


__all__ = ["Renderer", "SdfDensity", "SdfDirect", "SdfSurface"]
