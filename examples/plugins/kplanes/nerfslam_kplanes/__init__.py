"""K-Planes as a scene representation F (Fridovich-Keil, Meanti, Warburg, Recht and Kanazawa, "K-Planes:
Explicit Radiance Fields in Space, Time, and Appearance", CVPR 2023, section 3.1).

A static scene has the three space planes xy, xz, yz. At each scale a point's feature is the Hadamard
(element-wise) product of its three bilinear plane features, f = f_xy * f_xz * f_yz, and the scales'
features are concatenated. The product, unlike the tri-plane's sum, is non-zero only where all three
planes agree, so a plane can localise a feature along the axis it does not see. The planes start uniform
in [init_low, init_high] as the paper's (0.1, 0.5), so the product starts away from zero.

It plugs into the unified loop as an encoding of engine.fields.field.EncodedField: the geometry and colour
decoders and the three structures are the loop's own.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field as Key
from pydantic import model_validator
from torch import nn

from engine.fields.config import FieldConfigBase, level_cells
from engine.fields.encoding import Encoding, axis_cells
from engine.fields.field import EncodedField, Field
from engine.plugins import FieldPlugin

# (first, second) p_hat axes of each space plane; the first indexes the plane's width
SPACE_PLANES = ((0, 1), (0, 2), (1, 2))


class KPlanesConfig(FieldConfigBase):
    """The keys of `field.type: kplanes`."""

    type: Literal["kplanes"] = "kplanes"
    feature_dim: int = Key(8, ge=1, le=64, description="features per plane and scale")
    levels: int = Key(2, ge=1, le=8, description="scales (multiscale planes)")
    coarse_cell_m: float = Key(0.24, gt=0, le=100.0, description="plane cell of the coarsest scale (m)")
    fine_cell_m: float = Key(0.06, gt=0, le=100.0, description="plane cell of the finest scale (m)")
    init_low: float = Key(0.1, ge=-10.0, le=10.0, description="planes start uniform in [init_low, init_high]")
    init_high: float = Key(0.5, ge=-10.0, le=10.0, description="planes start uniform in [init_low, init_high]")
    decoder_hidden: int = Key(32, ge=1, le=1024, description="hidden channels of the decoders")
    decoder_hidden_layers: int = Key(2, ge=1, le=8, description="hidden layers of each decoder")

    @model_validator(mode="after")
    def _check(self):
        if self.fine_cell_m > self.coarse_cell_m:
            raise ValueError(f"fine_cell_m ({self.fine_cell_m}) must not exceed coarse_cell_m ({self.coarse_cell_m})")
        if self.levels == 1 and self.fine_cell_m != self.coarse_cell_m:
            raise ValueError("levels = 1 has a single cell size: set coarse_cell_m and fine_cell_m to the same value")
        if self.init_low >= self.init_high:
            raise ValueError(f"init_low ({self.init_low}) must be below init_high ({self.init_high})")
        return self


class KPlanes(Encoding):
    """Multiscale space planes, combined per scale by the Hadamard product: p_hat [N, 3] -> [N, levels * C]."""

    def __init__(self, extent: torch.Tensor, cells_m: list[float], feature_dim: int, low: float, high: float):
        super().__init__()
        self.out_dim = feature_dim * len(cells_m)
        self.planes = nn.ParameterList()
        for cell_m in cells_m:
            cells = axis_cells(extent, cell_m)
            for a, b in SPACE_PLANES:
                plane = torch.empty(1, feature_dim, cells[b] + 1, cells[a] + 1).uniform_(low, high)
                self.planes.append(nn.Parameter(plane))

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"plane": list(self.planes)}

    def forward(self, p_hat: torch.Tensor) -> torch.Tensor:
        g = p_hat.clamp(0.0, 1.0) * 2.0 - 1.0  # grid_sample's [-1, 1], pixel k of n cells at p_hat = k / n
        planes = list(self.planes)
        scales = []
        for first in range(0, len(planes), 3):
            product = None
            for plane, (a, b) in zip(planes[first : first + 3], SPACE_PLANES):
                uv = g[:, [a, b]][None, None]  # [1, 1, N, 2]
                f = F.grid_sample(plane, uv, mode="bilinear", padding_mode="border", align_corners=True)
                f = f.view(plane.shape[1], len(p_hat))
                product = f if product is None else product * f
            assert product is not None
            scales.append(product)
        return torch.cat(scales, 0).t()


def build(cfg: KPlanesConfig, bound: torch.Tensor) -> Field:
    extent = bound[:, 1] - bound[:, 0]

    def planes() -> KPlanes:
        cells = level_cells(cfg.coarse_cell_m, cfg.fine_cell_m, cfg.levels)
        return KPlanes(extent, cells, cfg.feature_dim, cfg.init_low, cfg.init_high)

    return EncodedField(
        bound,
        planes(),
        cfg.structure,
        appearance=planes() if cfg.structure == "decoupled" else None,
        h_dim=cfg.geo_feature_dim,
        hidden=cfg.decoder_hidden,
        hidden_layers=cfg.decoder_hidden_layers,
        bias=True,  # as the loop's plane encodings (tri-plane, factorisation): biased decoders, a tanh SDF
        sdf_tanh=True,
    )


KPLANES = FieldPlugin(
    type="kplanes",
    label="K-Planes",
    citation="Fridovich-Keil et al., K-Planes: Explicit Radiance Fields in Space, Time, and Appearance, CVPR 2023",
    config=KPlanesConfig,
    build=build,
    parameter_kinds=("plane", "decoder"),
)
