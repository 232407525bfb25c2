"""Each G on the analytic SDF of a plane, s = (d_plane - z) / T along the ray, plus hand-computed cases."""

import math

import pytest
import torch
from pydantic import TypeAdapter, ValidationError

from engine.render import build_renderer
from engine.config import RendererConfig
from engine.render.config import SdfDensityConfig, SdfDirectConfig, SdfSurfaceConfig
from engine.render.weights import SdfDensity, SdfSurface

T = 0.1
PLANES = torch.tensor([0.7, 1.9333, 2.5])  # plane depths at different phases of the sample grid


def plane_case(directions: torch.Tensor, spacing: float = 0.001):
    """Samples every `spacing` m of z-depth to 4 m on rays hitting the plane z_world = -d_plane.

    The plane's normal is the world z axis, so the SDF at z-depth z is (d_plane - z) for any ray
    direction (u, v, -1), and its gradient in normalised units is (0, 0, 1/T).
    """
    n = len(PLANES)
    z = torch.arange(0.0, 4.0, spacing, dtype=torch.float64).expand(n, -1)
    sdf = (PLANES.double()[:, None] - z) / T
    grad = torch.tensor([0.0, 0.0, 1.0 / T], dtype=torch.float64).expand(n, z.shape[1], 3)
    return sdf, z, directions.double().expand(n, 3), grad


@pytest.mark.parametrize("cfg", [SdfDirectConfig(), SdfSurfaceConfig()], ids=["direct", "surface"])
@pytest.mark.parametrize("progress", [0.0, 1.0])
def test_weights_peak_at_the_plane_and_depth_within_a_millimetre(cfg, progress):
    renderer = build_renderer(cfg).double()
    sdf, z, dirs, grad = plane_case(torch.tensor([0.0, 0.0, -1.0]))
    w = renderer.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=progress)
    peak = z.gather(1, w.argmax(1, keepdim=True))[:, 0]
    assert (peak - PLANES).abs().max() <= 0.0006  # the sample nearest the plane
    torch.testing.assert_close(w.sum(1), torch.ones(3, dtype=torch.float64), atol=1e-3, rtol=0)
    assert ((w * z).sum(1) - PLANES).abs().max() < 0.001


def truncated_plane_rays(depth: float):
    """A perfectly fitted truncated SDF of a plane at `depth`, sampled as the engine samples a ray: flat
    (s = 1) in free space, where a fitted field's gradient is tiny noise, not zero."""
    from engine.render.config import SamplingConfig
    from engine.render.sampling import sample_depths

    torch.manual_seed(0)
    rays = 512
    dirs = torch.tensor([[0.0, 0.0, -1.0]]).expand(rays, 3)
    z = sample_depths(
        torch.full((rays,), depth), torch.zeros(rays, 3), dirs, torch.tensor([[-5.0, 5.0]] * 3), SamplingConfig(), T
    )
    sdf = ((depth - z) / T).clamp(-1.0, 1.0)
    band = (depth - z).abs() < T
    grad = 1e-3 / T * torch.randn(rays, z.shape[1], 3)  # the fitted field's noise in the flat parts
    grad[band] = torch.tensor([0.0, 0.0, 1.0 / T])  # the plane's gradient inside the band
    return sdf, z, dirs, grad


def free_space_share(w: torch.Tensor, z: torch.Tensor, depth: float) -> torch.Tensor:
    return ((w * (z < depth - T)).sum(1) / w.sum(1)).mean()


@pytest.mark.parametrize("progress", [0.1, 1.0])
@pytest.mark.parametrize("depth", [1.0, 2.0, 3.0])
def test_neus_on_a_truncated_sdf_puts_no_weight_in_free_space(depth, progress):
    """Once the cos annealing has ended, NeuS's unnormalised directional derivative keeps flat free space
    transparent; a normalised gradient would turn the noise into unit cosines and make empty space opaque."""
    sdf, z, dirs, grad = truncated_plane_rays(depth)
    w = build_renderer(SdfSurfaceConfig()).weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=progress)
    assert free_space_share(w, z, depth) < 0.01
    composited = (w * z).sum(1) / w.sum(1)
    assert (composited - depth).abs().max() < 0.01


@pytest.mark.parametrize("depth", [1.0, 2.0, 3.0])
def test_the_half_cosine_anneal_leaks_into_free_space_unless_the_kernel_saturates_at_the_truncation(depth):
    """NeuS's half-cosine is -1/2 where the SDF is flat (cos = 0), a drop of half a step per interval in free
    space, where the truncated SDF is 1. With the reference implementation's sharpness (k = e^1.4 = 4) the
    logistic CDF is still 0.98 at s = 1, so each of those drops takes weight: at the start of an annealed
    sequence a fitted plane renders short by tens of centimetres. With the default k = 10 (docs/protocol.md)
    the CDF is 0.99995 at s = 1 and free space stays transparent through the anneal."""
    sdf, z, dirs, grad = truncated_plane_rays(depth)
    reference = SdfSurface(init_log_sharpness=1.4, anneal_fraction=0.1)
    start = reference.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=0.0)
    assert free_space_share(start, z, depth) > 0.2
    assert ((start * z).sum(1) / start.sum(1)).mean() < depth - 0.1
    default = SdfSurface(anneal_fraction=0.1)
    assert torch.exp(default.log_sharpness).item() == pytest.approx(10.0)
    start = default.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=0.0)
    assert free_space_share(start, z, depth) < 0.02
    assert (((start * z).sum(1) / start.sum(1)) - depth).abs().max() < 0.04
    unannealed = SdfSurface(init_log_sharpness=1.4, anneal_fraction=0.0)
    w = unannealed.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=0.0)
    assert free_space_share(w, z, depth) < 0.01


def test_the_default_sharpness_makes_the_surface_opaque_within_the_truncation_band():
    """At k = 4 the CDF is still 0.018 at s = -1, so 1.8 % of a ray passes through a fitted plane; at k = 10
    less than 0.01 % does."""
    sdf, z, dirs, grad = truncated_plane_rays(2.0)
    for log_k, opacity in [(1.4, (0.97, 0.99)), (math.log(10.0), (0.9999, 1.0001))]:
        w = SdfSurface(init_log_sharpness=log_k).weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=1.0)
        assert opacity[0] < w.sum(1).mean().item() < opacity[1]


def test_neus_uses_the_ray_direction_on_oblique_rays():
    renderer = SdfSurface().double()
    sdf, z, dirs, grad = plane_case(torch.tensor([0.6, -0.3, -1.0]))
    depth = (renderer.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=1.0) * z).sum(1)
    assert (depth - PLANES).abs().max() < 0.001
    # With the reference implementation's bug (ray origin instead of direction: here the origin is 0, so
    # cos = 0) the per-sample SDF change vanishes and no weight survives: the fix is what renders the plane.
    broken = renderer.weights(sdf, z, truncation=T, dirs=dirs, grad=torch.zeros_like(grad), progress=1.0)
    assert broken.sum(1).max() < 1e-3


def test_neus_alpha_and_cos_annealing_by_hand():
    renderer = SdfSurface(init_log_sharpness=1.5, anneal_fraction=0.1).double()
    assert [renderer.anneal_ratio(p) for p in (0.0, 0.05, 0.1, 0.7)] == [0.0, 0.5, 1.0, 1.0]
    k = math.exp(1.5)
    sdf = torch.tensor([[0.1, 0.0]], dtype=torch.float64)
    z = torch.tensor([[1.0, 1.02]], dtype=torch.float64)
    dirs = torch.tensor([[0.0, 0.0, -1.0]], dtype=torch.float64)
    grad = torch.tensor([[[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]], dtype=torch.float64)  # grazing: cos = 0
    for progress, iter_cos in [(0.0, -0.5), (0.05, -0.25), (0.5, 0.0)]:
        w = renderer.weights(sdf, z, truncation=T, dirs=dirs, grad=grad, progress=progress)
        half = iter_cos * 0.02 / (2 * T)
        sig = lambda x: 1 / (1 + math.exp(-x))  # noqa: E731
        alpha0 = max(0.0, (sig(k * (0.1 - half)) - sig(k * (0.1 + half))) / (sig(k * (0.1 - half)) + 1e-5))
        assert w[0, 0].item() == pytest.approx(alpha0, abs=1e-9)


def test_density_weights_by_hand_peak_just_in_front_of_the_plane():
    renderer = SdfDensity(beta=10.0).double()
    s = [0.6, 0.4, 0.2, 0.0, -0.2]  # 2 cm samples, the plane on the 4th
    sig = lambda x: 1 / (1 + math.exp(-x))  # noqa: E731
    alpha = [1 - math.exp(-10 * sig(-10 * si)) for si in s]
    expected, survive = [], 1.0
    for a in alpha:
        expected.append(a * survive)
        survive *= 1 - a + 1e-10
    z = torch.tensor([[0.94, 0.96, 0.98, 1.0, 1.02]], dtype=torch.float64)
    w = renderer.weights(torch.tensor([s], dtype=torch.float64), z, truncation=T)
    torch.testing.assert_close(w[0], torch.tensor(expected, dtype=torch.float64))
    # ESLAM's alpha = 1 - exp(-beta sig(-beta s)) has no interval length: at beta = 10 the sample 2 cm in
    # front already has alpha = 0.70, so the peak is the last sample in front of the plane and the depth
    # is pulled ~2 cm towards the camera (a trained field compensates by moving its zero crossing).
    # This G cannot composite a plane's depth within 1 mm; the published numbers were made with it.
    assert w[0].argmax().item() == 2
    depth = (w * z).sum().item()
    assert depth == pytest.approx(sum(e * zi for e, zi in zip(expected, [0.94, 0.96, 0.98, 1.0, 1.02])))
    assert 1.0 - 0.04 < depth < 1.0 - 0.01


def test_direct_keeps_only_the_first_surface():
    renderer = build_renderer(SdfDirectConfig())
    z = torch.arange(0.0, 3.0, 0.001).expand(1, -1)
    sdf = ((z - 1.25).abs() - 0.25) / T  # a 50 cm thick slab: surfaces at 1.0 and 1.5 m
    w = renderer.weights(sdf, z, truncation=T)
    assert w[z >= 1.1].abs().max() == 0  # masked from the first crossing + T on
    assert abs((w * z).sum().item() - 1.0) < 0.001
    # A sample exactly on the surface still counts as a crossing (s_k * s_k+1 < 0 would miss it and
    # keep only the samples within T of the ray start: no weight at all near the surface).
    z_on = torch.tensor([[0.9, 0.95, 1.0, 1.05, 1.1]])
    w_on = renderer.weights((1.0 - z_on) / T, z_on, truncation=T)
    assert w_on[0].argmax().item() == 2 and w_on.sum().item() == pytest.approx(1.0)


def test_learnable_beta_and_sharpness_are_parameters_only_when_asked():
    assert list(build_renderer(SdfDensityConfig()).parameters()) == []
    learnable = build_renderer(SdfDensityConfig(learnable=True))
    (beta,) = learnable.parameters()
    learnable.weights(torch.randn(4, 6), torch.rand(4, 6).sort(-1).values, truncation=T).sum().backward()
    assert beta.grad is not None and beta.grad.abs() > 0
    surface = build_renderer(SdfSurfaceConfig())
    assert [name for name, _ in surface.named_parameters()] == ["log_sharpness"] and surface.needs_gradient
    assert list(build_renderer(SdfSurfaceConfig(learnable=False)).parameters()) == []
    with pytest.raises(ValueError, match="gradient"):
        surface.weights(torch.zeros(1, 3), torch.zeros(1, 3), truncation=T)


def test_renderer_config_union():
    adapter = TypeAdapter(RendererConfig)
    assert isinstance(adapter.validate_python({"type": "sdf_density", "beta": 20}), SdfDensityConfig)
    with pytest.raises(ValidationError, match="sdf_direct"):
        adapter.validate_python({"type": "sdf_occupancy"})
    with pytest.raises(ValidationError, match="beta"):
        adapter.validate_python({"type": "sdf_density", "beta": -1})
    with pytest.raises(ValidationError, match="Extra inputs"):
        adapter.validate_python({"type": "sdf_direct", "beta": 10})
