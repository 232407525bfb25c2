"""Geometric rendering G and ray sampling: `build_renderer`, `sample_depths`, `render_rays`."""

from __future__ import annotations

from engine.render.config import RendererConfig, SamplingConfig, SdfDensityConfig, SdfDirectConfig
from engine.render.sampling import sample_depths
from engine.render.volume import RenderOutput, render_rays
from engine.render.weights import Renderer, SdfDensity, SdfDirect, SdfSurface


def build_renderer(cfg: RendererConfig) -> Renderer:
    """The renderer G described by cfg (move it to the run's device with `.to(device)`)."""
    # one branch per member of the union, so each reads only the keys its class has
    if isinstance(cfg, SdfDirectConfig):
        return SdfDirect()
    if isinstance(cfg, SdfDensityConfig):
        return SdfDensity(cfg.beta, cfg.learnable)
    return SdfSurface(cfg.init_log_sharpness, cfg.learnable, cfg.anneal_fraction)


__all__ = ["RenderOutput", "Renderer", "SamplingConfig", "build_renderer", "render_rays", "sample_depths"]
