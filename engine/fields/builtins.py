"""The built-in scene representations F (paper Table 1 and section 4.2), registered through the
`nerfslam.fields` entry points of pyproject.toml like any plugin (engine.plugins)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from engine.fields.config import (
    DenseField,
    FactorisationField,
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
from engine.fields.field import EncodedField, Field, FourierMLPField
from engine.fields.hash import HashGrid
from engine.fields.hybrid import HybridGridTriPlane
from engine.fields.triplane import TriPlane
from engine.labels import FIELD_LABELS
from engine.plugins import THE_PAPER, FieldPlugin

# (config, scene extent [3], level cells in metres) -> the spatial encoding of one plain F
EncodingMaker = Callable[[Any, torch.Tensor, list[float]], Encoding]


def _encoded_field(make: EncodingMaker, *, decomposition: bool) -> Callable[[Any, torch.Tensor], Field]:
    """The builder of a plain (non-hybrid) spatial F: its encoding, a decoupled appearance encoding of the same
    kind, and the two decoders."""

    def build(cfg: Any, bound: torch.Tensor) -> Field:
        extent = bound[:, 1] - bound[:, 0]
        appearance = None
        if cfg.structure == "decoupled":
            coarse, fine = cfg.appearance_cells()
            appearance = make(cfg, extent, level_cells(coarse, fine, cfg.levels))
        return EncodedField(
            bound,
            make(cfg, extent, level_cells(cfg.coarse_cell_m, cfg.fine_cell_m, cfg.levels)),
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

    return build


def _hybrid(make_grid: EncodingMaker) -> Callable[[Any, torch.Tensor], Field]:
    def build(cfg: Any, bound: torch.Tensor) -> Field:
        extent = bound[:, 1] - bound[:, 0]
        grid = make_grid(cfg, extent, level_cells(cfg.coarse_cell_m, cfg.fine_cell_m, cfg.levels))
        assert isinstance(grid, DenseGrid)  # a dense grid or its subclass HashGrid
        plane = TriPlane(extent, [cfg.plane_cell_m], cfg.feature_dim)
        return EncodedField(
            bound,
            HybridGridTriPlane(grid, plane),
            "coupled_base",
            hidden=cfg.decoder_hidden,
            hidden_layers=cfg.decoder_hidden_layers,
            bias=False,
        )

    return build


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


def _dense(cfg: Any, extent: torch.Tensor, cells: list[float]) -> Encoding:
    return DenseGrid(extent, cells, cfg.feature_dim)


def _hash(cfg: Any, extent: torch.Tensor, cells: list[float]) -> Encoding:
    return HashGrid(extent, cells, cfg.feature_dim, cfg.log2_table_size)


def _triplane(cfg: Any, extent: torch.Tensor, cells: list[float]) -> Encoding:
    return TriPlane(extent, cells, cfg.feature_dim)


def _factorisation(cfg: Any, extent: torch.Tensor, cells: list[float]) -> Encoding:
    return Factorisation(extent, cells, cfg.feature_dim)


MLP = FieldPlugin(
    type="mlp",
    label=FIELD_LABELS["mlp"],
    citation=f"{THE_PAPER}, Table 1 (MLP; iMAP's Fourier-feature MLP)",
    config=MLPField,
    build=_build_mlp,
    parameter_kinds=("decoder",),
    order=10,
)
DENSE = FieldPlugin(
    type="dense",
    label=FIELD_LABELS["dense"],
    citation=f"{THE_PAPER}, Table 1 (Phi_dense)",
    config=DenseField,
    build=_encoded_field(_dense, decomposition=False),
    parameter_kinds=("grid", "decoder"),
    sparse_kinds=("grid",),
    order=20,
)
HASH = FieldPlugin(
    type="hash",
    label=FIELD_LABELS["hash"],
    citation=f"{THE_PAPER}, Table 1 (Phi_hash; instant-ngp's hash grid)",
    config=HashField,
    build=_encoded_field(_hash, decomposition=False),
    parameter_kinds=("grid", "decoder"),
    sparse_kinds=("grid",),
    order=30,
)
TRIPLANE = FieldPlugin(
    type="triplane",
    label=FIELD_LABELS["triplane"],
    citation=f"{THE_PAPER}, Table 1 (Phi_tri)",
    config=TriplaneField,
    build=_encoded_field(_triplane, decomposition=True),
    parameter_kinds=("plane", "decoder"),
    order=40,
)
FACTORISATION = FieldPlugin(
    type="factorisation",
    label=FIELD_LABELS["factorisation"],
    citation=f"{THE_PAPER}, Table 1 (Phi_fac; TensoRF's vector-matrix factorisation)",
    config=FactorisationField,
    build=_encoded_field(_factorisation, decomposition=True),
    parameter_kinds=("plane", "decoder"),
    order=50,
)
DENSE_TRI = FieldPlugin(
    type="dense+tri",
    label=FIELD_LABELS["dense+tri"],
    citation=f"{THE_PAPER}, section 4.2 (Hybrid Encoding)",
    config=HybridDenseTriField,
    build=_hybrid(_dense),
    structures=("coupled_base",),
    sparse_kinds=("grid",),
    order=60,
)
HASH_TRI = FieldPlugin(
    type="hash+tri",
    label=FIELD_LABELS["hash+tri"],
    citation=f"{THE_PAPER}, section 4.2 (Hybrid Encoding)",
    config=HybridHashTriField,
    build=_hybrid(_hash),
    structures=("coupled_base",),
    sparse_kinds=("grid",),
    order=70,
)
