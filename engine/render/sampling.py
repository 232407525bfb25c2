"""Depths along camera rays (paper section 3.2, Sampling; docs/protocol.md, "sampling extents").

Rays are not normalised (camera-frame |z| = 1), so a sample depth z is a z-depth and p = o + z d.
Extents as the reference implementation. Rays with depth d > 0: `surface_samples` uniform on
d +- surface_band*T plus `free_samples` uniform on [0, free_range*d]. Rays without depth: all samples
uniform on [0, far], far = box exit + 0.01 m. Then sorted, and (with jitter) each sample is redrawn
uniformly between the midpoints to its neighbours. The jitter's uniform draws can be passed in, so that
repeated renders of the same rays (one frame's tracking iterations) place their samples identically.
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
