"""The one renderer entry point: sample rays, query the field, weigh with G, composite colour and depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from engine.fields.field import Field
from engine.render.config import SamplingConfig
from engine.render.sampling import importance_depths, sample_depths
from engine.render.weights import Renderer


@dataclass
class RenderOutput:
    rgb: torch.Tensor  # [R, 3] sum(w c)
    depth: torch.Tensor  # [R] sum(w z), z-depth in metres
    sdf: torch.Tensor  # [R, S] normalised SDF at the samples
    z: torch.Tensor  # [R, S] sample depths
    weights: torch.Tensor  # [R, S]


def _sdf_gradient(field: Field, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(sdf, rgb, d sdf / d points) with the gradient detached, keeping the graph for the loss."""
    keep_graph = torch.is_grad_enabled()
    with torch.enable_grad():
        if not points.requires_grad:
            points = points.detach().requires_grad_(True)
        sdf, rgb = field(points)
        (grad,) = torch.autograd.grad(sdf.sum(), points, retain_graph=keep_graph)
    if not keep_graph:  # e.g. evaluation renders under no_grad: drop the graph built for the gradient
        sdf, rgb = sdf.detach(), rgb.detach()
    return sdf, rgb, grad.detach()


def render_rays(
    field: Field,
    renderer: Renderer,
    rays_o: torch.Tensor,
    rays_d: torch.Tensor,
    depth: torch.Tensor,
    *,
    sampling: SamplingConfig,
    truncation: float,
    bound: torch.Tensor | np.ndarray,
    progress: float = 0.0,
    jitter_uniforms: torch.Tensor | None = None,
) -> RenderOutput:
    """Render R rays (origins and unnormalised directions [R, 3], measured depth [R], 0 = none).

    `progress` in [0, 1] is the position in the sequence (frame / last frame), read by SDF(surface);
    `jitter_uniforms` [R, S] fix the sampling jitter (engine.render.sampling). With
    `sampling.importance_samples` the weights of a first pass (no gradients) at those samples place that
    many more (the strategy study's sampling variant; docs/protocol.md).
    """
    with torch.no_grad():
        z = sample_depths(depth, rays_o.detach(), rays_d.detach(), bound, sampling, truncation, jitter_uniforms)
        if sampling.importance_samples:
            z = _with_importance_samples(field, renderer, rays_o, rays_d, z, sampling, truncation, progress)
    n_rays, n_samples = z.shape
    points = (rays_o[:, None, :] + z[..., None] * rays_d[:, None, :]).reshape(-1, 3)
    grad = None
    if renderer.needs_gradient:
        sdf, rgb, grad = _sdf_gradient(field, points)
        grad = grad.view(n_rays, n_samples, 3)
    else:
        sdf, rgb = field(points)
    sdf = sdf.view(n_rays, n_samples)
    rgb = rgb.view(n_rays, n_samples, 3)
    w = renderer.weights(sdf, z, truncation=truncation, dirs=rays_d, grad=grad, progress=progress)
    return RenderOutput(rgb=(w[..., None] * rgb).sum(1), depth=(w * z).sum(1), sdf=sdf, z=z, weights=w)


def _with_importance_samples(
    field: Field,
    renderer: Renderer,
    rays_o: torch.Tensor,
    rays_d: torch.Tensor,
    z: torch.Tensor,
    sampling: SamplingConfig,
    truncation: float,
    progress: float,
) -> torch.Tensor:
    """z [R, S] and `importance_samples` more depths drawn from its weights, sorted [R, S + n]."""
    n_rays, n_samples = z.shape
    points = (rays_o.detach()[:, None, :] + z[..., None] * rays_d.detach()[:, None, :]).reshape(-1, 3)
    grad = None
    if renderer.needs_gradient:
        sdf, _, grad = _sdf_gradient(field, points)
        grad = grad.view(n_rays, n_samples, 3)
    else:
        sdf, _ = field(points)
    w = renderer.weights(
        sdf.view(n_rays, n_samples), z, truncation=truncation, dirs=rays_d.detach(), grad=grad, progress=progress
    )
    extra = importance_depths(z, w.detach(), sampling.importance_samples)
    return torch.cat([z, extra], -1).sort(-1).values
