"""Decoders (spec section 4): small MLPs from features to the normalised SDF s and colour logits.

Raw outputs: s has no activation except tanh for the decomposition decoders (tri-plane, factorisation);
colour logits pass through a sigmoid in the field. In the coupled structure the SDF head also emits h.
"""
from __future__ import annotations

import torch
from torch import nn


def mlp(in_dim: int, out_dim: int, hidden: int, hidden_layers: int, bias: bool) -> nn.Sequential:
    """Linear-ReLU repeated `hidden_layers` times, then a Linear to out_dim (PyTorch default init)."""
    layers: list[nn.Module] = []
    width = in_dim
    for _ in range(hidden_layers):
        layers += [nn.Linear(width, hidden, bias=bias), nn.ReLU()]
        width = hidden
    layers.append(nn.Linear(width, out_dim, bias=bias))
    return nn.Sequential(*layers)


class GeometryHead(nn.Module):
    """x -> (s [N], h [N, h_dim] or None); h_dim = 0 outside the coupled structure."""

    def __init__(self, net: nn.Module, h_dim: int, tanh: bool):
        super().__init__()
        self.net = net
        self.h_dim = h_dim
        self.tanh = tanh

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        out = self.net(x)
        if self.tanh:  # the decomposition decoders bound s (and h) with tanh
            out = torch.tanh(out)
        return out[:, 0], (out[:, 1:] if self.h_dim else None)


class FourierTrunk(nn.Sequential):
    """The pure MLP's trunk (spec 4.3): `depth` Linear+ReLU layers, no skip connection."""

    def __init__(self, in_dim: int, width: int, depth: int):
        layers: list[nn.Module] = []
        for i in range(depth):
            layers += [nn.Linear(in_dim if i == 0 else width, width), nn.ReLU()]
        super().__init__(*layers)
