"""build_field for every F x structure: shapes, decoder inputs, parameter groups, configs, fitting a sphere."""

import re

import pytest
import torch
from pydantic import TypeAdapter, ValidationError

from engine.fields import build_field
from engine.config import FieldConfig
from engine.fields.config import LearningRates
from engine.fields.positional import FourierFeatures

FIELD_CONFIG = TypeAdapter(FieldConfig)
BOUND = [[-0.4, 0.4], [-0.3, 0.5], [-0.2, 0.3]]
SMALL_CELLS = {"coarse_cell_m": 0.2, "fine_cell_m": 0.05}
SMALL_MLP = {"width": 32, "fourier_features": 32, "fourier_scale": 4.0}
STRUCTURES = ["coupled_base", "coupled", "decoupled"]
PLAIN = ["dense", "hash", "triplane", "factorisation"]
CASES = (
    [("mlp", s) for s in STRUCTURES]
    + [(t, s) for t in PLAIN for s in STRUCTURES]
    + [("dense+tri", "coupled_base"), ("hash+tri", "coupled_base")]
)


def make_config(field_type: str, structure: str = "coupled_base", **extra):
    size = SMALL_MLP if field_type == "mlp" else SMALL_CELLS
    return FIELD_CONFIG.validate_python({"type": field_type, "structure": structure, **size, **extra})


def linear_shapes(module: torch.nn.Module) -> list[tuple[int, int]]:
    return [tuple(m.weight.shape) for m in module.modules() if isinstance(m, torch.nn.Linear)]


def first_linear_input(module: torch.nn.Module, run) -> torch.Tensor:
    """The input tensor the first Linear layer of `module` sees while `run()` executes."""
    seen = []
    linear = next(m for m in module.modules() if isinstance(m, torch.nn.Linear))
    handle = linear.register_forward_hook(lambda _m, inputs, _out: seen.append(inputs[0].detach()))
    try:
        run()
    finally:
        handle.remove()
    return seen[0]


@pytest.mark.parametrize("field_type,structure", CASES)
def test_shapes_ranges_and_parameter_groups(field_type, structure):
    field = build_field(make_config(field_type, structure), BOUND)
    points = torch.rand(64, 3) - 0.3
    sdf, rgb = field(points)
    assert sdf.shape == (64,) and rgb.shape == (64, 3)
    assert ((rgb > 0) & (rgb < 1)).all()
    torch.testing.assert_close(field.sdf(points), sdf)
    groups = field.param_groups(LearningRates(grid=0.1, plane=0.2, decoder=0.3))
    expected_kinds = {
        "mlp": {"decoder"},
        "dense": {"grid", "decoder"},
        "hash": {"grid", "decoder"},
        "triplane": {"plane", "decoder"},
        "factorisation": {"plane", "decoder"},
        "dense+tri": {"grid", "plane", "decoder"},
        "hash+tri": {"grid", "plane", "decoder"},
    }[field_type]
    assert {g["name"] for g in groups} == expected_kinds
    assert {g["name"]: g["lr"] for g in groups}.items() <= {"grid": 0.1, "plane": 0.2, "decoder": 0.3}.items()
    # The groups partition the parameters: nothing optimised twice, nothing forgotten.
    grouped = [id(p) for g in groups for p in g["params"]]
    assert sorted(grouped) == sorted(id(p) for p in field.parameters())
    assert field.num_parameters() == sum(p.numel() for p in field.parameters())
    assert field.size_mb() == pytest.approx(field.num_parameters() * 4 / 1024**2)


def test_colour_decoder_inputs_per_structure():
    points = torch.rand(5, 3) * 0.2
    p_hat = (points - torch.tensor(BOUND)[:, 0]) / torch.tensor([0.8, 0.8, 0.5])
    base = build_field(make_config("dense", "coupled_base"), BOUND)
    colour_in = first_linear_input(base.colour, lambda: base(points))
    torch.testing.assert_close(colour_in, torch.cat([p_hat, base.encoding(p_hat)], -1))
    coupled = build_field(make_config("hash", "coupled", geo_feature_dim=15), BOUND)
    colour_in = first_linear_input(coupled.colour, lambda: coupled(points))
    h = coupled.geometry.net(torch.cat([coupled.encoding(p_hat), p_hat], -1))[:, 1:]
    assert colour_in.shape == (5, 18)
    torch.testing.assert_close(colour_in, torch.cat([h, p_hat], -1))
    decoupled = build_field(make_config("triplane", "decoupled", app_fine_cell_m=0.1), BOUND)
    assert decoupled.appearance.cells[1] == (8, 8, 5) and decoupled.encoding.cells[1] == (16, 16, 10)
    colour_in = first_linear_input(decoupled.colour, lambda: decoupled(points))
    torch.testing.assert_close(colour_in, torch.cat([p_hat, decoupled.appearance(p_hat)], -1))


def test_hybrid_sdf_sees_grid_plane_gamma_and_colour_sees_gamma_grid():
    field = build_field(make_config("dense+tri"), BOUND)
    grid, plane = field.encoding.grid, field.encoding.plane
    with torch.no_grad():
        for level, value in enumerate([(1.0, 2.0), (3.0, 4.0)]):
            grid.tables[level].copy_(torch.tensor(value).expand_as(grid.tables[level]))
        for plane_tensor in plane.planes:
            plane_tensor.fill_(0.5)
    points = torch.rand(4, 3) * 0.2
    p_hat = (points - torch.tensor(BOUND)[:, 0]) / torch.tensor([0.8, 0.8, 0.5])
    sdf_in = first_linear_input(field.geometry, lambda: field(points))
    colour_in = first_linear_input(field.colour, lambda: field(points))
    torch.testing.assert_close(sdf_in, torch.cat([torch.tensor([1.0, 2, 3, 4, 1.5, 1.5]).expand(4, 6), p_hat], -1))
    torch.testing.assert_close(colour_in, torch.cat([p_hat, torch.tensor([1.0, 2, 3, 4]).expand(4, 4)], -1))
    # Hybrid decoders as the reference implementation: 9 -> 32 -> 1 and 7 -> 32 -> 3, no biases.
    assert linear_shapes(field.geometry) == [(32, 9), (1, 32)]
    assert linear_shapes(field.colour) == [(32, 7), (3, 32)]
    assert all(m.bias is None for m in field.modules() if isinstance(m, torch.nn.Linear))


def test_decoder_shapes_follow_the_paper():
    dense = build_field(FIELD_CONFIG.validate_python({"type": "dense", **SMALL_CELLS}), BOUND)
    assert linear_shapes(dense.geometry) == [(32, 7), (1, 32)]
    tri = build_field(make_config("triplane", "coupled"), BOUND)
    assert linear_shapes(tri.geometry) == [(32, 7), (32, 32), (16, 32)] and tri.geometry.net[0].bias is not None
    assert tri.geometry.tanh
    mlp = build_field(FIELD_CONFIG.validate_python({"type": "mlp"}), BOUND)
    assert tuple(mlp.fourier.B.shape) == (3, 93) and "fourier.B" not in dict(mlp.named_parameters())
    assert linear_shapes(mlp.trunk) == [(256, 93)] + [(256, 256)] * 3


def test_bad_configs_name_the_key():
    cases = {
        "structure 'decoupled' is not defined for the hybrid": {"type": "hash+tri", "structure": "decoupled"},
        "exists only in structure 'decoupled'": {"type": "dense", "app_fine_cell_m": 0.05},
        "fine_cell_m (0.5) must not exceed coarse_cell_m": {"type": "hash", "fine_cell_m": 0.5},
        "levels = 1": {"type": "triplane", "levels": 1},
        "Extra inputs are not permitted": {"type": "mlp", "levels": 2},
        "log2_table_size": {"type": "hash", "log2_table_size": 40},
    }
    for message, data in cases.items():
        with pytest.raises(ValidationError, match=re.escape(message)):
            FIELD_CONFIG.validate_python(data)
    with pytest.raises(ValueError, match="min < max"):
        build_field(make_config("dense"), [[0, 1], [1, 0], [0, 1]])
    with pytest.raises(ValueError, match=r"\[3, 2\]"):
        build_field(make_config("dense"), [[0, 1], [0, 1]])


def test_single_level_and_hybrid_paper_sizes():
    single = build_field(make_config("dense", levels=1, coarse_cell_m=0.1, fine_cell_m=0.1), BOUND)
    assert single.encoding.out_dim == 2 and single.encoding.cells == [(8, 8, 5)]
    hybrid = build_field(make_config("hash+tri", levels=16, feature_dim=2), BOUND)
    assert hybrid.encoding.out_dim == 16 * 2 + 2
    cells = [max(c) for c in hybrid.encoding.grid.cells]
    assert cells[0] == 4 and cells[-1] == 16 and cells == sorted(cells)


# Each F in the structure the paper's initialisation study picks (Table 1), hybrids in their only one.
PAPER_STRUCTURES = {
    "mlp": "coupled",
    "dense": "coupled_base",
    "hash": "decoupled",
    "triplane": "decoupled",
    "factorisation": "decoupled",
    "dense+tri": "coupled_base",
    "hash+tri": "coupled_base",
}


@pytest.mark.parametrize("field_type,structure", PAPER_STRUCTURES.items())
def test_every_field_fits_a_sphere(field_type, structure):
    torch.manual_seed(0)
    # A 2^10-row table makes the hash grids' fine level (17 x 17 x 11 vertices) really hashed.
    extra = {"log2_table_size": 10} if field_type.startswith("hash") else {}
    field = build_field(make_config(field_type, structure, **extra), BOUND)
    optimiser = torch.optim.Adam(field.param_groups(LearningRates()))
    centre, radius, truncation = torch.tensor([0.0, 0.1, 0.05]), 0.2, 0.2

    def loss_on(points):
        target = ((points - centre).norm(dim=-1) - radius) / truncation
        sdf, rgb = field(points)
        # A truncated SDF target (the tanh-bounded decomposition decoders cannot exceed 1) and a colour ramp.
        return ((sdf - target.clamp(-1, 1)) ** 2).mean() + ((rgb - points.add(0.5).clamp(0, 1)) ** 2).mean()

    lo, hi = torch.tensor(BOUND)[:, 0], torch.tensor(BOUND)[:, 1]
    probe = lo + (hi - lo) * torch.rand(2000, 3, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        initial = loss_on(probe).item()
    for _ in range(100):
        loss = loss_on(lo + (hi - lo) * torch.rand(512, 3))
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
    with torch.no_grad():
        final = loss_on(probe).item()
    assert final < initial / 10, (initial, final)


def test_fourier_cos_makes_the_encoding_shift_invariant():
    torch.manual_seed(0)
    sin_only = FourierFeatures(64, 10.0)
    torch.manual_seed(0)
    sin_cos = FourierFeatures(64, 10.0, cos=True)
    torch.testing.assert_close(sin_only.B, sin_cos.B)  # the same seed draws the same frequencies
    x = torch.tensor([[0.02, 0.03, 0.01], [0.31, 0.52, 0.44]])
    shift = torch.tensor([0.4, 0.3, 0.35])
    phase = x @ sin_cos.B
    torch.testing.assert_close(sin_cos(x), torch.cat([torch.sin(phase), torch.cos(phase)], -1))
    assert sin_cos.out_dim == 128 and sin_only.out_dim == 64

    def kernel(encoding, p, q):
        return (encoding(p[None]) * encoding(q[None])).sum().item()

    # sin + cos: k(p, q) = sum_b cos(b.(p - q)) depends on p - q only, so a shift of both keeps it.
    p, q = x[0], x[0] + torch.tensor([0.01, 0.0, 0.0])
    assert kernel(sin_cos, p, q) == pytest.approx(kernel(sin_cos, p + shift, q + shift), abs=1e-4)
    # sin alone: next to the box's minimum corner every feature is close to 0, so the encoding of the
    # same pair of points carries a quarter of the energy there that it has after the shift (8.0 / 31.1).
    assert kernel(sin_only, p, q) < 0.3 * kernel(sin_only, p + shift, q + shift)


def test_mlp_with_fourier_cos_doubles_the_trunk_input():
    field = build_field(make_config("mlp", "coupled", fourier_cos=True), BOUND)
    assert linear_shapes(field.trunk)[0] == (32, 64)
    assert linear_shapes(field.colour)[0] == (32, 15 + 64)  # colour reads [h, gamma]
    sdf, rgb = field(torch.rand(5, 3) * 0.2)
    assert sdf.shape == (5,) and rgb.shape == (5, 3)
