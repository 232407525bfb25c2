"""Scene representations F: `build_field(cfg, bound)` turns a FieldConfig into a `Field`.

Components are looked up in an explicit type -> builder table; a config never names a Python path.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from engine.fields.config import (
    DenseField,
    FactorisationField,
    FieldConfig,
    HashField,
    HybridDenseTriField,
    HybridHashTriField,
    MLPField,
    TriplaneField,
    level_cells,
)
from engine.fields.dense import DenseGrid
from engine.fields.encoding import Encoding
from engine.fields.factorisation import Factorisation
from engine.fields.field import EncodedField, Field, FourierMLPField, as_bound
from engine.fields.hash import HashGrid
from engine.fields.hybrid import HybridGridTriPlane
from engine.fields.triplane import TriPlane


# the plain (non-hybrid) spatial encodings, built by _build_grid_or_plane
GridOrPlaneConfig = DenseField | HashField | TriplaneField | FactorisationField


def _spatial_encoding(cfg: GridOrPlaneConfig, extent: torch.Tensor, coarse: float, fine: float) -> Encoding:
    cells = level_cells(coarse, fine, cfg.levels)
    if isinstance(cfg, HashField):
        return HashGrid(extent, cells, cfg.feature_dim, cfg.log2_table_size)
    if isinstance(cfg, DenseField):
        return DenseGrid(extent, cells, cfg.feature_dim)
    if isinstance(cfg, TriplaneField):
        return TriPlane(extent, cells, cfg.feature_dim)
    return Factorisation(extent, cells, cfg.feature_dim)


def _build_grid_or_plane(cfg: GridOrPlaneConfig, bound: torch.Tensor) -> Field:
    extent = bound[:, 1] - bound[:, 0]
    decomposition = isinstance(cfg, (TriplaneField, FactorisationField))
    appearance = None
    if cfg.structure == "decoupled":
        appearance = _spatial_encoding(cfg, extent, *cfg.appearance_cells())
    return EncodedField(
        bound,
        _spatial_encoding(cfg, extent, cfg.coarse_cell_m, cfg.fine_cell_m),
        cfg.structure,
        appearance=appearance,
        h_dim=cfg.geo_feature_dim,
        hidden=cfg.decoder_hidden,
        hidden_layers=cfg.decoder_hidden_layers,
        # As the reference implementation: grid decoders have no biases; decomposition decoders have
        # biases and a tanh SDF
        bias=decomposition,
        sdf_tanh=decomposition,
    )


def _build_hybrid(cfg: HybridDenseTriField | HybridHashTriField, bound: torch.Tensor) -> Field:
    extent = bound[:, 1] - bound[:, 0]
    cells = level_cells(cfg.coarse_cell_m, cfg.fine_cell_m, cfg.levels)
    grid: DenseGrid  # or its subclass HashGrid
    if isinstance(cfg, HybridHashTriField):
        grid = HashGrid(extent, cells, cfg.feature_dim, cfg.log2_table_size)
    else:
        grid = DenseGrid(extent, cells, cfg.feature_dim)
    plane = TriPlane(extent, [cfg.plane_cell_m], cfg.feature_dim)
    return EncodedField(
        bound,
        HybridGridTriPlane(grid, plane),
        "coupled_base",
        hidden=cfg.decoder_hidden,
        hidden_layers=cfg.decoder_hidden_layers,
        bias=False,
    )


def _build_mlp(cfg: MLPField, bound: torch.Tensor) -> Field:
    return FourierMLPField(
        bound,
        cfg.structure,
        n_features=cfg.fourier_features,
        scale=cfg.fourier_scale,
        width=cfg.width,
        depth=cfg.depth,
        h_dim=cfg.geo_feature_dim,
        cos=cfg.fourier_cos,
    )


# Each builder takes the config classes of its keys, not the whole union: build_field picks it by cfg.type,
# which the discriminator ties to the class, a pairing the checker cannot see in a dict, hence Any.
FIELD_BUILDERS: dict[str, Callable[[Any, torch.Tensor], Field]] = {
    "mlp": _build_mlp,
    "dense": _build_grid_or_plane,
    "hash": _build_grid_or_plane,
    "triplane": _build_grid_or_plane,
    "factorisation": _build_grid_or_plane,
    "dense+tri": _build_hybrid,
    "hash+tri": _build_hybrid,
}


def build_field(cfg: FieldConfig, bound: torch.Tensor | np.ndarray) -> Field:
    """The field F described by cfg over the scene box bound [3, 2] (metres), on the CPU.

    Parameters are drawn from torch's global generator (seed it for reproducibility); move the field
    to the run's device with `.to(device)`.
    """
    if cfg.type not in FIELD_BUILDERS:
        raise ValueError(f"field type '{cfg.type}' has its own pipeline and is not built by build_field")
    return FIELD_BUILDERS[cfg.type](cfg, as_bound(bound))


__all__ = ["Field", "build_field"]
