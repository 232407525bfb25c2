"""Geometric rendering G and ray sampling: `build_renderer`, `sample_depths`, `render_rays`.

Every G, built-in or not, is a plugin of the registry (engine.plugins), named by its config's `type`.
"""

from __future__ import annotations

from engine.plugins import PluginError, renderer_plugin, run_builder
from engine.render.config import RendererConfigBase, SamplingConfig
from engine.render.sampling import sample_depths
from engine.render.volume import RenderOutput, render_rays
from engine.render.weights import Renderer


def build_renderer(cfg: RendererConfigBase) -> Renderer:
    """The renderer G described by cfg (move it to the run's device with `.to(device)`)."""
    plugin = renderer_plugin(cfg.type)
    renderer = run_builder("renderer", cfg.type, lambda: plugin.build(cfg))
    if not isinstance(renderer, Renderer):
        raise PluginError(
            f"renderer.type {cfg.type!r}: its builder returned a {type(renderer).__name__}, not a Renderer", "renderer"
        )
    if renderer.needs_gradient != plugin.needs_gradient:
        raise PluginError(
            f"renderer.type {cfg.type!r}: its renderer's needs_gradient ({renderer.needs_gradient}) differs from "
            f"the plugin's ({plugin.needs_gradient})",
            "renderer",
        )
    return renderer


__all__ = ["RenderOutput", "Renderer", "SamplingConfig", "build_renderer", "render_rays", "sample_depths"]
