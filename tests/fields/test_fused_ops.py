"""The fused grid interpolation, the plane samplers and the shape-aware Linear against plain autograd of the same
formulas or finite differences."""

import pytest
import torch

from engine.fields.decoders import _ONEDNN_LINEAR, Linear, _linear, _onednn_fits, mlp
from engine.fields.dense import DenseGrid
from engine.fields.factorisation import Factorisation
from engine.fields.hash import HashGrid
from engine.fields.triplane import TriPlane

EXTENT = torch.tensor([1.0, 0.5, 0.3], dtype=torch.float64)


def reference_grid(grid: DenseGrid, p_hat: torch.Tensor) -> torch.Tensor:
    """The dense grid's trilinear interpolation written as plain differentiable torch ops."""
    p_hat = p_hat.clamp(0.0, 1.0)
    features = []
    for level, table in enumerate(grid.tables):
        cells = grid.cells_tensor[level]
        q = p_hat * cells
        i0 = torch.minimum(q.floor().long(), cells - 1)
        frac = q - i0
        out = 0.0
        for kz in (0, 1):
            for ky in (0, 1):
                for kx in (0, 1):
                    row = grid.index(level, i0[:, 0] + kx, i0[:, 1] + ky, i0[:, 2] + kz)
                    w = (frac[:, 0] if kx else 1 - frac[:, 0]) * (frac[:, 1] if ky else 1 - frac[:, 1])
                    w = w * (frac[:, 2] if kz else 1 - frac[:, 2])
                    out = out + w[:, None] * table[row]
        features.append(out)
    return torch.cat(features, -1)


def outputs_and_gradients(fn, module: torch.nn.Module, p: torch.Tensor, weights: torch.Tensor) -> list[torch.Tensor]:
    """[fn(p), the gradient of sum(fn(p) * weights) at p, then that of each of module's trained parameters]."""
    module.zero_grad(set_to_none=True)
    x = p.clone().requires_grad_(True)
    out = fn(x)
    (out * weights).sum().backward()
    return [out.detach(), x.grad, *(param.grad.clone() for param in module.parameters() if param.requires_grad)]


@pytest.mark.parametrize("grid_class", [DenseGrid, HashGrid])
# the position gradient's two ways to sum over channels; 1 double channel is one 8-byte word per row, which
# engine/fields/rows.py gathers as a 1-D tensor
@pytest.mark.parametrize("channels", [1, 3, 6])
def test_grid_values_and_both_gradients_match_plain_autograd(grid_class, channels):
    torch.manual_seed(0)
    kwargs = {"log2_table_size": 6} if grid_class is HashGrid else {}
    grid = grid_class(EXTENT, [0.24, 0.05], channels, **kwargs).double()
    for table in grid.tables:
        table.data.normal_()
    # points inside, on the faces and outside the box (clamped there)
    p = torch.cat(
        [
            torch.rand(200, 3, dtype=torch.float64),
            torch.tensor([[0.0, 1.0, 0.5], [1.2, -0.1, 0.3]], dtype=torch.float64),
        ]
    )
    weights = torch.randn(len(p), grid.out_dim, dtype=torch.float64)
    out, gx, *gt = outputs_and_gradients(grid, grid, p, weights)
    ref, ref_gx, *ref_gt = outputs_and_gradients(lambda x: reference_grid(grid, x), grid, p, weights)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gx, ref_gx, rtol=1e-10, atol=1e-10)
    for a, b in zip(gt, ref_gt):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)


def test_grid_gradcheck_in_double():
    torch.manual_seed(1)
    grid = DenseGrid(EXTENT, [0.24], 2).double()
    grid.tables[0].data.normal_()
    p = (torch.rand(20, 3, dtype=torch.float64) * 0.9 + 0.05).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, t: grid(x), (p, grid.tables[0]), eps=1e-6, atol=1e-6)


@pytest.mark.parametrize("encoding_class", [TriPlane, Factorisation])
def test_plane_encodings_gradcheck_in_double(encoding_class):
    """The planes (and lines) sampled at strided coordinate views: values and gradients by finite differences,
    for the points and for every plane."""
    torch.manual_seed(2)
    encoding = encoding_class(EXTENT, [0.24, 0.1], 2).double()
    params = list(encoding.parameters())
    for param in params:
        param.data.normal_()
    p = (torch.rand(15, 3, dtype=torch.float64) * 0.9 + 0.05).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x, *planes: encoding(x), (p, *params), eps=1e-6, atol=1e-6)


def reference_planes(encoding: TriPlane | Factorisation, p_hat: torch.Tensor) -> torch.Tensor:
    """Both plane encodings with an index into each grid_sample output (the engine reshapes instead): the same
    products and sums in the same order. The factorisation's lines are sampled as grid_sample images of width 1,
    at a stacked line coordinate tensor (the engine interpolates them itself)."""
    planes = encoding if isinstance(encoding, TriPlane) else encoding.planes

    def sample(plane, uv):
        return torch.nn.functional.grid_sample(
            plane, uv[None, None], mode="bilinear", padding_mode="border", align_corners=True
        )[0, :, 0]

    g = p_hat.clamp(0.0, 1.0) * 2.0 - 1.0
    uv = (g[:, 0:2], g[:, 0::2], g[:, 1:3])
    features = torch.cat([sum(map(sample, planes.level_planes(level), uv)) for level in range(len(planes.cells))], 0)
    if isinstance(encoding, TriPlane):
        return features.t()
    uv = torch.stack([torch.zeros_like(g), g], -1)
    lines = list(encoding.lines)
    line_sums = [sum(sample(lines[3 * level + a], uv[:, a]) for a in range(3)) for level in range(len(planes.cells))]
    return (features * torch.cat(line_sums, 0)).t()


def test_triplane_equals_the_indexed_form_bit_for_bit():
    """Reshaping grid_sample's output, instead of indexing it, changes no value: the features, the point gradient
    and every plane's gradient equal the indexed form exactly (float32)."""
    torch.manual_seed(3)
    encoding = TriPlane(EXTENT.float(), [0.24, 0.1], 2)
    for param in encoding.parameters():
        param.data.normal_()
    p = torch.cat([torch.rand(500, 3), torch.tensor([[0.0, 1.0, 0.5], [1.2, -0.1, 0.3]])])
    weights = torch.randn(len(p), encoding.out_dim)
    engine = outputs_and_gradients(encoding, encoding, p, weights)
    indexed = outputs_and_gradients(lambda x: reference_planes(encoding, x), encoding, p, weights)
    for a, b in zip(engine, indexed):
        assert torch.equal(a, b)


@pytest.mark.parametrize("trained", [False, True])
def test_factorisation_lines_match_grid_sample(trained):
    """The lines interpolated by the engine's own node give what grid_sample gives them as images of width 1:
    features, point gradient and (when trained) every plane's and line's gradient, in double. Points outside
    the box are clamped onto it (zero gradient along the clamped axis both ways); on a face itself the two
    differ by design (the engine's one-sided slope against grid_sample's 0), so the faces are left out of the
    gradient check."""
    torch.manual_seed(5)
    encoding = Factorisation(EXTENT, [0.24, 0.1], 3).double()
    for param in encoding.parameters():
        param.data.normal_()
        param.requires_grad_(trained)
    inside = torch.rand(400, 3, dtype=torch.float64)
    outside = torch.tensor([[1.2, 0.4, 0.3], [0.5, -0.1, 0.7], [0.2, 0.6, 1.5]], dtype=torch.float64)
    p = torch.cat([inside, outside])
    weights = torch.randn(len(p), encoding.out_dim, dtype=torch.float64)
    engine = outputs_and_gradients(encoding, encoding, p, weights)
    sampled = outputs_and_gradients(lambda x: reference_planes(encoding, x), encoding, p, weights)
    assert len(engine) == len(sampled) == (2 + len(list(encoding.parameters())) if trained else 2)
    for a, b in zip(engine, sampled):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)
    assert torch.equal(engine[1][len(inside) :].diagonal(), torch.zeros(3, dtype=torch.float64))  # the clamped axes
    face = torch.tensor([[0.0, 1.0, 0.5]], dtype=torch.float64)
    torch.testing.assert_close(encoding(face), reference_planes(encoding, face), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("shape", [(7, 32), (32, 1), (32, 3), (11, 32), (40, 16)])
@pytest.mark.parametrize("bias", [False, True])
def test_linear_backward_matches_nn_linear(shape, bias):
    torch.manual_seed(2)
    fast = Linear(*shape, bias=bias)
    plain = torch.nn.Linear(*shape, bias=bias)
    plain.load_state_dict(fast.state_dict())
    x = torch.randn(300, shape[0])
    grad = torch.randn(300, shape[1])
    grads = []
    for layer in (fast, plain):
        xi = x.clone().requires_grad_(True)
        out = layer(xi)
        out.backward(grad)
        grads.append([out.detach(), xi.grad, *(p.grad for p in layer.parameters())])
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-4)  # sums of 300 products ~ 17: fp32 rounding


@pytest.mark.skipif(_ONEDNN_LINEAR is None, reason="this torch build has no oneDNN")
def test_small_layers_run_on_onednn_and_match_mkl():
    """The decoders' small layers take oneDNN's inner product, one-output and 256-wide layers MKL's gemm, and
    both give torch's linear to float32 rounding (the summation order inside each library differs)."""
    torch.manual_seed(4)
    for (in_dim, out_dim), onednn in {
        (7, 32): True,
        (32, 32): True,
        (32, 3): True,
        (32, 1): False,
        (256, 256): False,
    }.items():
        x, weight, bias = torch.randn(1000, in_dim), torch.randn(out_dim, in_dim), torch.randn(out_dim)
        assert _onednn_fits(x, weight) is onednn
        torch.testing.assert_close(_linear(x, weight, bias), torch.nn.functional.linear(x, weight, bias))
    assert not _onednn_fits(torch.randn(10, 7, dtype=torch.float64), torch.randn(32, 7, dtype=torch.float64))


def test_mlp_keeps_the_state_dict_layout_of_plain_linear_relu_layers():
    net = mlp(7, 4, 32, 2, bias=True)
    assert list(net.state_dict()) == ["0.weight", "0.bias", "2.weight", "2.bias", "4.weight", "4.bias"]
    assert all(m.inplace for m in net if isinstance(m, torch.nn.ReLU))
