"""Decoders: the small MLPs of paper Table 1, from features to the normalised SDF s and colour logits.

Raw outputs: s has no activation except tanh for the decomposition decoders (tri-plane, factorisation);
colour logits pass through a sigmoid in the field. In the coupled structure the SDF head also emits h.
"""

from __future__ import annotations

import torch
from torch import nn


def _find_onednn_linear():
    """oneDNN's inner product on dense CPU tensors (the operator torch's compiler emits for CPU linears), or
    None where this torch build has no oneDNN or the operator fails a 2 x 3 product (a private operator,
    so it is tried once rather than trusted)."""
    if not torch.backends.mkldnn.is_available():
        return None
    try:
        linear = torch.ops.mkldnn._linear_pointwise
        x, weight = torch.arange(6.0).view(2, 3), torch.ones(4, 3)
        if torch.equal(linear(x, weight, torch.ones(4), "none", [], ""), torch.tensor([[4.0] * 4, [13.0] * 4])):
            return linear
    except (AttributeError, RuntimeError):
        pass
    return None


_ONEDNN_LINEAR = _find_onednn_linear()


def _onednn_fits(x: torch.Tensor, weight: torch.Tensor) -> bool:
    """Whether x W^T runs as oneDNN's inner product: float32 on the CPU, a layer of at most 128 inputs and
    2 to 64 outputs. Where measured (docs/benchmarks.md), MKL is as fast or faster for one output and for the
    pure MLP's 256-wide layers."""
    out_dim, in_dim = weight.shape
    return (
        _ONEDNN_LINEAR is not None
        and x.device.type == "cpu"
        and x.dtype == torch.float32
        and in_dim <= 128
        and 2 <= out_dim <= 64
    )


def _linear(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """x W^T + b, by oneDNN where `_onednn_fits`, else by torch's linear (MKL's gemm on the CPU)."""
    if _onednn_fits(x, weight):
        return _ONEDNN_LINEAR(x, weight, bias, "none", [], "")
    return nn.functional.linear(x, weight, bias)


class _LinearFunction(torch.autograd.Function):
    """y = x W^T + b with a backward that picks its matrix-product layout by the layer's shape.

    The decoders see ~10^5 samples per step through layers as narrow as 7 inputs; for a layer with fewer
    inputs than outputs, the CPU BLAS computes grad_x = g W and grad_W = g^T x several times slower than
    the same products written as (W^T g^T)^T and (x^T g)^T (docs/benchmarks.md), so those are used there.
    W^T is copied to a contiguous [in, out] first (a few hundred floats): with both operands transposed
    views, MKL on an AVX-512 Xeon takes a path about 8x slower than either layout (docs/benchmarks.md).
    The values are the same products; only the summation order inside the BLAS may differ.

    On the CPU, the forward and grad_x of the decoders' small layers run as oneDNN inner products instead of
    MKL's gemm (`_onednn_fits`), which is faster for these shapes (docs/benchmarks.md).
    """

    @staticmethod
    def forward(ctx, x, weight, bias):
        ctx.save_for_backward(x, weight)
        ctx.has_bias = bias is not None
        return _linear(x, weight, bias)

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        narrow = weight.shape[1] < weight.shape[0]  # fewer inputs than outputs
        grad_x = grad_w = grad_b = None
        if ctx.needs_input_grad[0]:
            if _onednn_fits(grad, weight):
                grad_x = _ONEDNN_LINEAR(grad, weight.t().contiguous(), None, "none", [], "")
            else:
                grad_x = (weight.t().contiguous() @ grad.t()).t() if narrow else grad @ weight
        if ctx.needs_input_grad[1]:
            grad_w = (x.t() @ grad).t().contiguous() if narrow else grad.t() @ x
        if ctx.has_bias and ctx.needs_input_grad[2]:
            grad_b = grad.sum(0)
        return grad_x, grad_w, grad_b


class Linear(nn.Linear):
    """nn.Linear (same parameters, init and state dict) with the shape-aware backward of _LinearFunction."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.dim() != 2:
            return super().forward(x)
        return _LinearFunction.apply(x, self.weight, self.bias)


def mlp(in_dim: int, out_dim: int, hidden: int, hidden_layers: int, bias: bool) -> nn.Sequential:
    """Linear-ReLU repeated `hidden_layers` times, then a Linear to out_dim (PyTorch default init).

    The ReLUs work in place: a Linear saves its input, not its output, so nothing needs the value the
    ReLU overwrites, and each layer allocates one activation fewer.
    """
    layers: list[nn.Module] = []
    width = in_dim
    for _ in range(hidden_layers):
        layers += [Linear(width, hidden, bias=bias), nn.ReLU(inplace=True)]
        width = hidden
    layers.append(Linear(width, out_dim, bias=bias))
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
    """The pure MLP's trunk (paper Table 1, MLP): `depth` Linear+ReLU layers, no skip connection (the
    reference implementation declares a skip after layer 4, which its 4 layers never reach)."""

    def __init__(self, in_dim: int, width: int, depth: int):
        layers: list[nn.Module] = []
        for i in range(depth):
            layers += [Linear(in_dim if i == 0 else width, width), nn.ReLU(inplace=True)]
        super().__init__(*layers)
