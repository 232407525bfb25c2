"""Fields F: points in world metres -> (normalised SDF s, colour in [0, 1]) (paper section 3.1, eqs. 1, 6).

`Field` holds the scene box and the normalisation p_hat = (p - b_min) / (b_max - b_min); two families:
- `EncodedField`: a spatial encoding (dense, hash, tri-plane, factorisation, hybrid) and two small MLPs;
- `FourierMLPField`: the pure MLP on Fourier features.
Both implement the three structures. Decoder inputs are ordered [features, gamma] for the SDF head and
[gamma, features] (or [h, gamma] when coupled) for the colour head; gamma is the identity p_hat.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import torch
from torch import nn

from engine.fields.config import LearningRates, Structure
from engine.fields.decoders import FourierTrunk, GeometryHead, mlp
from engine.fields.encoding import Encoding
from engine.fields.positional import FourierFeatures


def as_bound(bound: torch.Tensor | np.ndarray) -> torch.Tensor:
    """A validated [3, 2] float64 scene box [[xmin, xmax], [ymin, ymax], [zmin, zmax]] in metres."""
    b = torch.as_tensor(bound, dtype=torch.float64, device="cpu")  # CPU even under torch.device("meta")
    if b.shape != (3, 2) or not torch.isfinite(b).all():
        raise ValueError(f"bound must be a finite [3, 2] array of [min, max] per axis, got shape {tuple(b.shape)}")
    if not (b[:, 1] > b[:, 0]).all():
        raise ValueError(f"bound: every axis needs min < max, got {b.tolist()}")
    return b


class Field(nn.Module, ABC):
    """A scene representation over a box; subclasses define `forward`, `sdf` and `parameter_kinds`."""

    bound_min: torch.Tensor  # buffer [3]
    bound_size: torch.Tensor  # buffer [3]

    def __init__(self, bound: torch.Tensor | np.ndarray):
        super().__init__()
        b = as_bound(bound)
        self.register_buffer("bound_min", b[:, 0].float())
        self.register_buffer("bound_size", (b[:, 1] - b[:, 0]).float())

    def normalise(self, points: torch.Tensor) -> torch.Tensor:
        """p_hat = (p - b_min) / (b_max - b_min): the box maps to [0, 1]^3."""
        return (points - self.bound_min) / self.bound_size

    @abstractmethod
    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(sdf [N] in truncation units, rgb [N, 3] in [0, 1]) at points [N, 3] in world metres."""

    @abstractmethod
    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        """Normalised SDF [N] only (no colour head): for meshing and SDF gradients."""

    @abstractmethod
    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        """Parameters grouped by learning-rate kind: "grid", "plane", "decoder"."""

    def param_groups(self, lrs: LearningRates) -> list[dict]:
        """Adam parameter groups [{"name", "params", "lr"}], one per non-empty kind."""
        return [
            {"name": kind, "params": params, "lr": getattr(lrs, kind)}
            for kind, params in self.parameter_kinds().items()
            if params
        ]

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def size_mb(self) -> float:
        """Parameter memory in MiB (numel * element size over the parameters)."""
        return sum(p.numel() * p.element_size() for p in self.parameters()) / 1024**2


class EncodedField(Field):
    """Spatial encoding + geometry MLP + colour MLP in one of the three structures (paper eq. 6;
    docs/protocol.md, "coupled structure").

    coupled_base: colour sees [gamma, encoding channels `colour_channels`];
    coupled:      the SDF head also emits h (h_dim) and colour sees [h, gamma];
    decoupled:    colour sees [gamma, appearance encoding] of its own.
    """

    def __init__(
        self,
        bound: torch.Tensor | np.ndarray,
        encoding: Encoding,
        structure: Structure,
        *,
        appearance: Encoding | None = None,
        h_dim: int = 15,
        hidden: int = 32,
        hidden_layers: int = 1,
        bias: bool = False,
        sdf_tanh: bool = False,
    ):
        super().__init__(bound)
        if (structure == "decoupled") != (appearance is not None):
            raise ValueError("an appearance encoding is given exactly for the decoupled structure")
        self.structure = structure
        self.encoding = encoding
        self.appearance = appearance
        h_dim = h_dim if structure == "coupled" else 0
        self.geometry = GeometryHead(mlp(encoding.out_dim + 3, 1 + h_dim, hidden, hidden_layers, bias), h_dim, sdf_tanh)
        colour_in = {
            "coupled_base": 3 + encoding.colour_dim,
            "coupled": h_dim + 3,
            "decoupled": 3 + (appearance.out_dim if appearance is not None else 0),
        }[structure]
        self.colour = mlp(colour_in, 3, hidden, hidden_layers, bias)

    def _geometry(self, p_hat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        features = self.encoding(p_hat)
        s, h = self.geometry(torch.cat([features, p_hat], -1))
        return features, s, h

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p_hat = self.normalise(points)
        features, s, h = self._geometry(p_hat)
        if self.structure == "coupled":
            assert h is not None  # the coupled SDF head emits h (h_dim > 0)
            colour_in = torch.cat([h, p_hat], -1)
        elif self.structure == "decoupled":
            assert self.appearance is not None  # __init__: decoupled has an appearance encoding
            colour_in = torch.cat([p_hat, self.appearance(p_hat)], -1)
        else:
            colour_in = torch.cat([p_hat, features[:, self.encoding.colour_channels]], -1)
        return s, torch.sigmoid(self.colour(colour_in))

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        return self._geometry(self.normalise(points))[1]

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        kinds: dict[str, list[nn.Parameter]] = {"grid": [], "plane": []}
        for encoding in (self.encoding, self.appearance):
            if encoding is not None:
                for kind, params in encoding.parameter_kinds().items():
                    kinds[kind] += params
        kinds["decoder"] = list(self.geometry.parameters()) + list(self.colour.parameters())
        return kinds


class FourierMLPField(Field):
    """The pure MLP (paper Table 1, MLP): trunk of `depth` x `width` on Fourier features, 32-wide heads (the
    reference implementation's sizes).

    coupled_base: the colour head reads the shared trunk; coupled: colour reads [h, Fourier features];
    decoupled: colour has a second trunk on the same Fourier features.
    """

    HEAD_HIDDEN = 32

    def __init__(
        self,
        bound: torch.Tensor | np.ndarray,
        structure: Structure,
        *,
        n_features: int = 93,
        scale: float = 25.0,
        width: int = 256,
        depth: int = 4,
        h_dim: int = 15,
        cos: bool = False,
    ):
        super().__init__(bound)
        self.structure = structure
        self.fourier = FourierFeatures(n_features, scale, cos)
        gamma_dim = self.fourier.out_dim
        self.trunk = FourierTrunk(gamma_dim, width, depth)
        h_dim = h_dim if structure == "coupled" else 0
        self.geometry = GeometryHead(mlp(width, 1 + h_dim, self.HEAD_HIDDEN, 1, True), h_dim, tanh=False)
        self.colour_trunk = FourierTrunk(gamma_dim, width, depth) if structure == "decoupled" else None
        colour_in = h_dim + gamma_dim if structure == "coupled" else width
        self.colour = mlp(colour_in, 3, self.HEAD_HIDDEN, 1, True)

    def forward(self, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        gamma = self.fourier(self.normalise(points))
        trunk = self.trunk(gamma)
        s, h = self.geometry(trunk)
        if self.structure == "coupled":
            colour_in = torch.cat([h, gamma], -1)
        elif self.structure == "decoupled":
            assert self.colour_trunk is not None  # __init__ builds it for decoupled
            colour_in = self.colour_trunk(gamma)
        else:
            colour_in = trunk
        return s, torch.sigmoid(self.colour(colour_in))

    def sdf(self, points: torch.Tensor) -> torch.Tensor:
        return self.geometry(self.trunk(self.fourier(self.normalise(points))))[0]

    def parameter_kinds(self) -> dict[str, list[nn.Parameter]]:
        return {"decoder": list(self.parameters())}
