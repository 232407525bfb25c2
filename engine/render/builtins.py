"""The built-in geometric rendering functions G (paper Table 1), registered through the `nerfslam.renderers`
entry points of pyproject.toml like any plugin (engine.plugins)."""

from __future__ import annotations

from engine.labels import RENDERER_LABELS
from engine.plugins import THE_PAPER, RendererPlugin
from engine.render.config import SdfDensityConfig, SdfDirectConfig, SdfSurfaceConfig
from engine.render.weights import SdfDensity, SdfDirect, SdfSurface

SDF_DIRECT = RendererPlugin(
    type="sdf_direct",
    label=RENDERER_LABELS["sdf_direct"],
    citation=f"{THE_PAPER}, Table 1 (SDF(direct), as Co-SLAM)",
    config=SdfDirectConfig,
    build=lambda cfg: SdfDirect(),
    order=10,
)
SDF_DENSITY = RendererPlugin(
    type="sdf_density",
    label=RENDERER_LABELS["sdf_density"],
    citation=f"{THE_PAPER}, Table 1 (SDF(density), as ESLAM)",
    config=SdfDensityConfig,
    build=lambda cfg: SdfDensity(cfg.beta, cfg.learnable),
    order=20,
)
SDF_SURFACE = RendererPlugin(
    type="sdf_surface",
    label=RENDERER_LABELS["sdf_surface"],
    citation=f"{THE_PAPER}, Table 1 (SDF(surface), NeuS's unbiased weights)",
    config=SdfSurfaceConfig,
    build=lambda cfg: SdfSurface(cfg.init_log_sharpness, cfg.learnable, cfg.anneal_fraction),
    needs_gradient=True,
    order=30,
)
