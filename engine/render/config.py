"""Typed configuration of the geometric rendering function G (paper Table 1) and of the ray sampling
(paper section 3.2, Sampling).

The built-in G are "sdf_direct", "sdf_density", "sdf_surface" (registered in engine.render.builtins;
engine.config's `RendererConfig` is the union of every installed G, plugins included).

The SDF truncation T is NOT part of these models: the field's output unit (SDF in units of T), the
sampling band, SDF(direct) and the losses all share it, so it lives once in the experiment config
(engine/config.py, key `truncation_m`, default `DEFAULT_TRUNCATION_M` = 0.1 m) and is passed to
`sample_depths`, `Renderer.weights` and `render_rays` as `truncation`.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, model_validator

from engine.strict import StrictModel

DEFAULT_TRUNCATION_M = 0.1


class RendererConfigBase(StrictModel):
    """What every G's config has; a plugin's config derives from it (docs/extending.md)."""

    type: str


class SdfDirectConfig(RendererConfigBase):
    """SDF(direct), Co-SLAM style: w = sig(s/T) sig(-s/T), first-surface mask, normalised (paper Table 1)."""

    type: Literal["sdf_direct"] = "sdf_direct"


class SdfDensityConfig(RendererConfigBase):
    """SDF(density), ESLAM style: alpha = 1 - exp(-beta sig(-beta s)) (paper Table 1)."""

    type: Literal["sdf_density"] = "sdf_density"
    beta: float = Field(10.0, gt=0, le=1e4, description="initial beta on the normalised SDF")
    learnable: bool = Field(False, description="optimise beta with the map (the published numbers kept it fixed at 10)")


# ln 10: k = 10 on the normalised SDF, the kernel scale of SDF(direct) (1/T) and SDF(density) (beta), so the
# three G start equally sharp (docs/protocol.md, "SDF(surface)"); the reference implementation used 1.4.
NEUS_START_LOG_SHARPNESS = math.log(10.0)


class SdfSurfaceConfig(RendererConfigBase):
    """SDF(surface), NeuS: alpha from the logistic CDF of the SDF at the interval ends (paper Table 1;
    docs/protocol.md, "SDF(surface)")."""

    type: Literal["sdf_surface"] = "sdf_surface"
    init_log_sharpness: float = Field(
        NEUS_START_LOG_SHARPNESS, ge=-10.0, le=10.0, description="log of the initial sharpness k on the normalised SDF"
    )
    learnable: bool = Field(True, description="optimise the sharpness with the map")
    anneal_fraction: float = Field(
        0.1, ge=0.0, le=1.0, description="fraction of the sequence over which the cos annealing ends (0: none)"
    )


class SamplingConfig(StrictModel):
    """Depths along a ray (paper section 3.2, Sampling): a surface band around the measured depth plus
    free-space samples."""

    free_samples: int = Field(48, ge=0, le=1024, description="uniform samples on [0, free_range * depth]")
    surface_samples: int = Field(12, ge=0, le=1024, description="uniform samples on depth +- surface_band*T")
    surface_band: float = Field(1.5, ge=0.0, le=100.0, description="half-width of the band in units of T")
    free_range: float = Field(1.2, gt=0.0, le=100.0, description="free samples reach this multiple of depth")
    jitter: bool = Field(True, description="stratified jitter between midpoints of the sorted samples")
    importance_samples: int = Field(
        0,
        ge=0,
        le=1024,
        description="the strategy study's sampling variant (docs/protocol.md): this many more samples per ray, "
        "drawn from the weights of a first pass over the others (0: off, the paper's protocol)",
    )

    @model_validator(mode="after")
    def _enough_samples(self):
        if self.samples_per_ray < 2:
            raise ValueError("free_samples + surface_samples must be at least 2 (the paper uses 48 + 12)")
        return self

    @property
    def samples_per_ray(self) -> int:
        """The samples placed before the importance draws (those fix the jitter's shape)."""
        return self.free_samples + self.surface_samples


__all__ = [
    "DEFAULT_TRUNCATION_M",
    "RendererConfigBase",
    "SamplingConfig",
    "SdfDensityConfig",
    "SdfDirectConfig",
    "SdfSurfaceConfig",
]
