"""Depths along camera rays (paper section 3.2, Sampling; docs/protocol.md, "sampling extents").

Rays are not normalised (camera-frame |z| = 1), so a sample depth z is a z-depth and p = o + z d.
Extents as the reference implementation. Rays with depth d > 0: `surface_samples` uniform on
d +- surface_band*T plus `free_samples` uniform on [0, free_range*d]. Rays without depth: all samples
uniform on [0, far], far = box exit + 0.01 m. Then sorted, and (with jitter) each sample is redrawn
uniformly between the midpoints to its neighbours. The jitter's uniform draws can be passed in, so that
repeated renders of the same rays (one frame's tracking iterations) place their samples identically.

`importance_depths` is the strategy study's sampling variant (docs/protocol.md, "Strategy variants"):
further samples drawn by inverse transform from the piecewise-constant density that a first pass's
weights put on the intervals between the samples (NeRF's hierarchical sampling, one level).
"""

from __future__ import annotations

import numpy as np
import torch

from engine.render.config import SamplingConfig

FAR_MARGIN_M = 0.01


def box_exit(rays_o: torch.Tensor, rays_d: torch.Tensor, bound: torch.Tensor) -> torch.Tensor:
    """Ray parameter [R] where each ray leaves the box bound [3, 2] (slab method; 0 if already outside)."""
    safe_d = torch.where(rays_d.abs() < 1e-12, torch.full_like(rays_d, 1e-12), rays_d)
    t_lo = (bound[:, 0] - rays_o) / safe_d
    t_hi = (bound[:, 1] - rays_o) / safe_d
    return torch.maximum(t_lo, t_hi).min(-1).values.clamp_min(0.0)


def stratified_jitter(z: torch.Tensor, uniforms: torch.Tensor | None = None) -> torch.Tensor:
    """Replace each sorted z[:, k] by a uniform draw between the midpoints to its neighbours; `uniforms`
    (shape of z, values in [0, 1)) are those draws, fresh from torch's generator when None."""
    mids = 0.5 * (z[:, 1:] + z[:, :-1])
    lower = torch.cat([z[:, :1], mids], -1)
    upper = torch.cat([mids, z[:, -1:]], -1)
    return lower + (upper - lower) * (torch.rand_like(z) if uniforms is None else uniforms)


def sample_depths(
    depth: torch.Tensor,
    rays_o: torch.Tensor,
    rays_d: torch.Tensor,
    bound: torch.Tensor | np.ndarray,
    cfg: SamplingConfig,
    truncation: float,
    jitter_uniforms: torch.Tensor | None = None,
) -> torch.Tensor:
    """Sorted sample depths z [R, S] (S = free + surface samples) for rays with measured depth [R] (0 = none);
    `jitter_uniforms` [R, S] fix the jitter's draws (see stratified_jitter)."""
    n = cfg.samples_per_ray
    bound = torch.as_tensor(bound, dtype=rays_o.dtype, device=rays_o.device)
    has_depth = (depth > 0) & torch.isfinite(depth)
    d = torch.where(has_depth, depth, torch.zeros_like(depth))[:, None]
    t_surface = torch.linspace(0.0, 1.0, cfg.surface_samples, device=depth.device, dtype=rays_o.dtype)
    t_free = torch.linspace(0.0, 1.0, cfg.free_samples, device=depth.device, dtype=rays_o.dtype)
    band = cfg.surface_band * truncation
    with_depth = torch.cat([d - band + 2.0 * band * t_surface, cfg.free_range * d * t_free], -1)
    far = box_exit(rays_o, rays_d, bound)[:, None] + FAR_MARGIN_M
    without_depth = far * torch.linspace(0.0, 1.0, n, device=depth.device, dtype=rays_o.dtype)
    z = torch.where(has_depth[:, None], with_depth, without_depth).sort(-1).values
    return stratified_jitter(z, jitter_uniforms) if cfg.jitter else z


def importance_depths(
    z: torch.Tensor, weights: torch.Tensor, count: int, uniforms: torch.Tensor | None = None
) -> torch.Tensor:
    """`count` depths per ray [R, count] drawn from the intervals between the sorted samples z [R, S], each
    interval [z_k, z_k+1] with probability proportional to (w_k + w_k+1) / 2 and uniformly inside it.

    `uniforms` [R, count] in [0, 1) are the draws (fresh when None). A ray whose weights are all zero
    draws uniformly over [z_0, z_S-1], as if every interval weighed the same per metre.
    """
    widths = (z[:, 1:] - z[:, :-1]).clamp_min(0.0)
    mass = 0.5 * (weights[:, 1:] + weights[:, :-1]).clamp_min(0.0)
    empty = mass.sum(-1, keepdim=True) <= 0
    mass = torch.where(empty, widths, mass) + 1e-12  # the guard keeps a zero-width ray finite
    cdf = torch.cat([torch.zeros_like(mass[:, :1]), mass.cumsum(-1)], -1)
    cdf = cdf / cdf[:, -1:]
    u = torch.rand(z.shape[0], count, dtype=z.dtype, device=z.device) if uniforms is None else uniforms
    upper = torch.searchsorted(cdf.contiguous(), u.contiguous(), right=True).clamp(1, widths.shape[1])
    lower = upper - 1
    c0, c1 = cdf.gather(1, lower), cdf.gather(1, upper)
    z0, z1 = z.gather(1, lower), z.gather(1, upper)
    share = ((u - c0) / (c1 - c0).clamp_min(1e-12)).clamp(0.0, 1.0)
    return z0 + share * (z1 - z0)
