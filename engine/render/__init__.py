"""Geometric rendering G and ray sampling: `build_renderer`, `sample_depths`, `render_rays`."""
from __future__ import annotations

from typing import Callable

from engine.render.config import RendererConfig, SamplingConfig
from engine.render.sampling import sample_depths
from engine.render.volume import RenderOutput, render_rays
from engine.render.weights import Renderer, SdfDensity, SdfDirect, SdfSurface

RENDERER_BUILDERS: dict[str, Callable[[RendererConfig], Renderer]] = {
    "sdf_direct": lambda cfg: SdfDirect(),
    "sdf_density": lambda cfg: SdfDensity(cfg.beta, cfg.learnable),
    "sdf_surface": lambda cfg: SdfSurface(cfg.init_log_sharpness, cfg.learnable, cfg.anneal_fraction),
}


def build_renderer(cfg: RendererConfig) -> Renderer:
    """The renderer G described by cfg (move it to the run's device with `.to(device)`)."""
    return RENDERER_BUILDERS[cfg.type](cfg)


__all__ = ["RenderOutput", "Renderer", "SamplingConfig", "build_renderer", "render_rays", "sample_depths"]
