"""Occupancy rendering as a rendering function G (Oechsle, Peng and Geiger, "UNISURF: Unifying Neural
Implicit Surfaces and Radiance Fields for Multi-View Reconstruction", ICCV 2021, section 3; Zhu et al.,
"NICE-SLAM: Neural Implicit Scalable Encoding for SLAM", CVPR 2022, section 3.2).

A sample's occupancy o_i in [0, 1] is its alpha: w_i = o_i prod_{j<i} (1 - o_j), with no interval length
(UNISURF's discrete rendering). The loop's fields give a normalised SDF s (truncation units, positive in
front of the surface), so o = sigmoid(-k s): k is the occupancy field's sharpness, 10 by default, the kernel
scale the built-in G start with (1/T and beta on the normalised SDF), optionally learnable.
"""

from __future__ import annotations

import math
from typing import Literal

import torch
from pydantic import Field as Key
from torch import nn

from engine.plugins import RendererPlugin
from engine.render.config import RendererConfigBase
from engine.render.weights import Renderer


class OccupancyConfig(RendererConfigBase):
    """The keys of `renderer.type: occupancy`."""

    type: Literal["occupancy"] = "occupancy"
    sharpness: float = Key(10.0, gt=0, le=1e4, description="k of o = sigmoid(-k s) on the normalised SDF")
    learnable: bool = Key(False, description="optimise k with the map (as log k, so it stays positive)")


class Occupancy(Renderer):
    """w_i = o_i prod_{j<i} (1 - o_j), o = sigmoid(-k s)."""

    def __init__(self, sharpness: float = 10.0, learnable: bool = False):
        super().__init__()
        log_k = torch.tensor(math.log(sharpness))
        if learnable:
            self.log_sharpness = nn.Parameter(log_k)
        else:
            self.register_buffer("log_sharpness", log_k)

    def weights(self, sdf, z, *, truncation, dirs=None, grad=None, progress=0.0):
        occupancy = torch.sigmoid(-torch.exp(self.log_sharpness) * sdf)
        free = torch.cumprod(1.0 - occupancy, -1)  # prod_{j<=i} (1 - o_j)
        return occupancy * torch.cat([torch.ones_like(free[:, :1]), free[:, :-1]], -1)


OCCUPANCY = RendererPlugin(
    type="occupancy",
    label="Occupancy",
    citation="Oechsle et al., UNISURF, ICCV 2021; Zhu et al., NICE-SLAM, CVPR 2022",
    config=OccupancyConfig,
    build=lambda cfg: Occupancy(cfg.sharpness, cfg.learnable),
)
