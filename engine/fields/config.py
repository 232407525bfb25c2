"""Typed configuration of a scene representation F (paper section 3.1: Table 1 and eq. 6).

One model per built-in F, selected by the discriminator `type`:
"mlp", "dense", "hash", "triplane", "factorisation", "dense+tri", "hash+tri" (registered in
engine.fields.builtins; engine.config's `FieldConfig` is the union of every installed F, plugins included).
Every key has the paper's default, unknown keys are rejected and combinations the paper does not define
(e.g. a hybrid in the decoupled structure) fail with a message naming the key.

Learning rates: each field config carries `lr` (a `LearningRates`: grid / plane / decoder, all 0.01 as
the reference implementation's `map_lr`). The mapper builds its Adam groups with
`field.param_groups(cfg.field.lr)`; the loop config (engine/config.py) does not hold map learning rates
of its own.

Grid resolutions are per axis in metres (docs/protocol.md, "grid cells"): level l of L has cells of
c_l = coarse_cell_m * (fine_cell_m / coarse_cell_m) ** (l / (L - 1)), i.e. geometric between the two,
and an axis of length A gets ceil(A / c_l) cells (so no cell is larger than asked).
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from engine.strict import StrictModel

Structure = Literal["coupled_base", "coupled", "decoupled"]


class LearningRates(StrictModel):
    """Adam learning rates per parameter kind (0.01 for every map group, as the reference implementation)."""

    grid: float = Field(0.01, gt=0, le=1.0, description="dense / hash grid tables")
    plane: float = Field(0.01, gt=0, le=1.0, description="tri-plane planes and factorisation lines")
    decoder: float = Field(0.01, gt=0, le=1.0, description="MLP decoder weights")


class FieldConfigBase(StrictModel):
    """Keys every F of the unified loop has; a plugin's config derives from it (docs/extending.md)."""

    type: str
    structure: Structure = Field(
        "coupled_base",
        description="coupled_base: colour reuses the geometry features; coupled: colour sees a "
        "geo_feature_dim-d feature h from the SDF head; decoupled: colour has its own encoding",
    )
    geo_feature_dim: int = Field(15, ge=1, le=256, description="size of h in the coupled structure")
    lr: LearningRates = Field(default_factory=LearningRates)


class _LevelledField(FieldConfigBase):
    """Common keys of the spatial encodings (grids, planes, hybrids)."""

    feature_dim: int = Field(2, ge=1, le=64, description="features per level")
    levels: int = Field(2, ge=1, le=32, description="resolution levels")
    coarse_cell_m: float = Field(0.24, gt=0, le=100.0, description="cell size of the coarsest level (m)")
    fine_cell_m: float = Field(0.02, gt=0, le=100.0, description="cell size of the finest level (m)")
    decoder_hidden: int = Field(32, ge=1, le=1024, description="hidden channels of the decoders")

    @model_validator(mode="after")
    def _check_levels(self):
        if self.fine_cell_m > self.coarse_cell_m:
            raise ValueError(f"fine_cell_m ({self.fine_cell_m}) must not exceed coarse_cell_m ({self.coarse_cell_m})")
        if self.levels == 1 and self.fine_cell_m != self.coarse_cell_m:
            raise ValueError("levels = 1 has a single cell size: set coarse_cell_m and fine_cell_m to the same value")
        return self


class _GridOrPlaneField(_LevelledField):
    """Keys shared by the plain (non-hybrid) spatial encodings: the decoupled appearance encoding."""

    app_coarse_cell_m: float | None = Field(
        None, gt=0, le=100.0, description="decoupled only: appearance coarse cell (m); default = geometry"
    )
    app_fine_cell_m: float | None = Field(
        None, gt=0, le=100.0, description="decoupled only: appearance fine cell (m); default = geometry"
    )

    @model_validator(mode="after")
    def _check_appearance(self):
        if self.structure != "decoupled" and (self.app_coarse_cell_m is not None or self.app_fine_cell_m is not None):
            raise ValueError(
                "app_coarse_cell_m / app_fine_cell_m configure the appearance encoding, which exists only "
                "in structure 'decoupled'; remove them or set structure: decoupled"
            )
        coarse, fine = self.appearance_cells()
        if fine > coarse:
            raise ValueError(f"app_fine_cell_m ({fine}) must not exceed app_coarse_cell_m ({coarse})")
        if self.levels == 1 and fine != coarse:
            raise ValueError("levels = 1: set app_coarse_cell_m and app_fine_cell_m to the same value")
        return self

    def appearance_cells(self) -> tuple[float, float]:
        """(coarse, fine) cell sizes of the decoupled appearance encoding in metres."""
        coarse = self.coarse_cell_m if self.app_coarse_cell_m is None else self.app_coarse_cell_m
        fine = self.fine_cell_m if self.app_fine_cell_m is None else self.app_fine_cell_m
        return coarse, fine


class MLPField(FieldConfigBase):
    """Pure MLP (paper Table 1, MLP) on Gaussian Fourier features sin(p_hat B), B ~ N(0, 1) * fourier_scale,
    fixed; [sin, cos] with `fourier_cos` (docs/benchmarks.md measures it on the lab loop)."""

    type: Literal["mlp"] = "mlp"
    fourier_features: int = Field(93, ge=1, le=4096)
    fourier_scale: float = Field(25.0, gt=0, le=1000.0)
    fourier_cos: bool = Field(
        False, description="encode [sin(p_hat B), cos(p_hat B)], shift invariant (the reference: sin only)"
    )
    width: int = Field(256, ge=1, le=4096)
    depth: int = Field(4, ge=1, le=16, description="Linear+ReLU layers of the trunk")


class DenseField(_GridOrPlaneField):
    """Multi-level dense feature grid, trilinear interpolation (paper Table 1, Phi_dense)."""

    type: Literal["dense"] = "dense"
    decoder_hidden_layers: int = Field(1, ge=1, le=8, description="hidden layers of each decoder MLP")


class HashField(_GridOrPlaneField):
    """Multi-level hash grid with the instant-ngp spatial hash (paper Table 1, Phi_hash; the boards' Sparse)."""

    type: Literal["hash"] = "hash"
    log2_table_size: int = Field(19, ge=4, le=26, description="entries per level = 2 ** log2_table_size")
    decoder_hidden_layers: int = Field(1, ge=1, le=8, description="hidden layers of each decoder MLP")


class TriplaneField(_GridOrPlaneField):
    """Tri-plane, sum of the three plane features per level (paper Table 1, Phi_tri)."""

    type: Literal["triplane"] = "triplane"
    decoder_hidden_layers: int = Field(2, ge=1, le=8, description="hidden layers of each decoder MLP")


class FactorisationField(_GridOrPlaneField):
    """(sum of the three planes) * (sum of the three lines) per level (paper Table 1, Phi_fac)."""

    type: Literal["factorisation"] = "factorisation"
    decoder_hidden_layers: int = Field(2, ge=1, le=8, description="hidden layers of each decoder MLP")


class _HybridField(_LevelledField):
    """Grid levels plus a single-level tri-plane joined to the coarse level (paper section 4.2, Hybrid
    Encoding)."""

    plane_cell_m: float = Field(0.24, gt=0, le=100.0, description="cell size of the tri-plane (m)")
    decoder_hidden_layers: int = Field(1, ge=1, le=8, description="hidden layers of each decoder MLP")

    @model_validator(mode="after")
    def _check_structure(self):
        if self.structure != "coupled_base":
            raise ValueError(
                f"structure '{self.structure}' is not defined for the hybrid encodings (the paper's hybrid "
                "has one grid and one set of planes shared by geometry and colour): use coupled_base"
            )
        return self


class HybridDenseTriField(_HybridField):
    type: Literal["dense+tri"] = "dense+tri"


class HybridHashTriField(_HybridField):
    type: Literal["hash+tri"] = "hash+tri"
    log2_table_size: int = Field(19, ge=4, le=26, description="entries per level = 2 ** log2_table_size")


def level_cells(coarse_cell_m: float, fine_cell_m: float, levels: int) -> list[float]:
    """Cell size in metres of every level, geometric from coarse to fine."""
    if levels == 1:
        return [coarse_cell_m]
    ratio = fine_cell_m / coarse_cell_m
    return [coarse_cell_m * ratio ** (level / (levels - 1)) for level in range(levels)]


__all__ = [
    "DenseField",
    "FactorisationField",
    "FieldConfigBase",
    "HashField",
    "HybridDenseTriField",
    "HybridHashTriField",
    "LearningRates",
    "MLPField",
    "Structure",
    "TriplaneField",
    "level_cells",
]
